"""Figures from stored results, ready for a paper: trajectories (top view, like the paper's Fig. 3),
error over time (per sequence, and a summary per condition), per-condition box plots (translation
and rotation RPE). Reads the files :mod:`vobench.runner` writes; draws with matplotlib (Agg).

Every figure draws each method in the one order and colour of :mod:`vobench.style` (the same in
every figure and every result set); the reference rows (zero-motion, the constant-velocity
oracle) are drawn only with ``references=True``, since they set the axis range without being
candidates. Axis labels carry units ("m per frame": RPE with delta 1 frame), box plots the number
of sequences per box, ground truth is drawn dashed black above the estimates, and a sample frame
is shown only with its label (camera, time).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vobench import formats
from vobench.data.base import CONDITIONS
from vobench.errors import DataError
from vobench.method_api import Status
from vobench.records import read_metrics, read_status_file
from vobench.style import GROUNDTRUTH_STYLE, REFERENCE_METHODS, SHORT_LABELS, ordered, style_of

__all__ = ["sequence_results", "plot_trajectories", "plot_error_over_time", "plot_condition_boxes",
           "plot_error_over_time_by_condition", "error_over_time_frame", "plot_calibration", "plot_all",
           "sample_frame", "plot_degradation", "plot_fault_frames", "UNITS"]

#: axis labels of the stored errors (RPE: delta 1 frame, so "per frame")
UNITS = {"rpe_errors": "RPE translation (m per frame)", "rpe_rot_errors": "RPE rotation (deg per frame)"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _keep(method: str, references: bool) -> bool:
    return references or method not in REFERENCE_METHODS


def sequence_results(results_dir, sequence: str) -> dict:
    """method -> {"status", "estimate" (aligned, as scored), "groundtruth", "rpe_errors",
    "rpe_rot_errors" (deg, when stored), "condition"} for one sequence, in the fixed method order
    (:func:`vobench.style.ordered`); methods without a complete result carry only their status.

    A committed fault run (``results_dir`` = ``ROOT/faults/<name>``) keeps no aligned estimate or
    ground truth (README 'Camera faults'): there the estimate is ``estimate.tum`` matched to the
    clean run's ground truth of the sequence (``ROOT/<method>/<sequence>/groundtruth.tum`` of every
    method, the same vehicle poses) and aligned by the transform its ``metrics.json`` stored, which
    is what the scoring did; a method whose frames the clean ground truth lacks carries only its
    status."""
    out, clean_truth = {}, None
    for seq_dir in sorted(Path(results_dir).glob(f"*/{sequence}")):
        status_path = seq_dir / "status.json"
        if not status_path.is_file():
            continue
        status = read_status_file(status_path)
        entry = {"status": status.get("status"), "condition": status.get("condition"),
                 "reason": status.get("reason", "")}
        complete = status.get("status") == Status.COMPLETE
        if complete and not (seq_dir / "estimate_aligned.tum").is_file() and (seq_dir / "estimate.tum").is_file():
            if clean_truth is None:
                clean_truth = _clean_groundtruth(Path(results_dir), sequence)
            metrics = read_metrics(seq_dir / "metrics.json")
            rebuilt = _realigned(seq_dir, metrics, clean_truth)
            if rebuilt is not None:
                entry["estimate"], entry["groundtruth"] = rebuilt
                entry.update(_metric_errors(metrics))
        elif complete and (seq_dir / "estimate_aligned.tum").is_file():
            entry["estimate"] = formats.read_tum(seq_dir / "estimate_aligned.tum")
            entry["groundtruth"] = formats.read_tum(seq_dir / "groundtruth.tum")
            metrics = read_metrics(seq_dir / "metrics.json")
            entry.update(_metric_errors(metrics))
        out[seq_dir.parent.name] = entry
    return {m: out[m] for m in ordered(out)}


def _metric_errors(metrics) -> dict:
    entry = {"frames_matched": metrics.match.matched, "frames_expected": metrics.match.expected}
    if metrics.rpe is not None:
        entry["rpe_errors"] = metrics.rpe.errors
    if metrics.rpe_rot is not None:
        entry["rpe_rot_errors"] = metrics.rpe_rot.errors
    return entry


def _clean_groundtruth(fault_root: Path, sequence: str):
    """The clean run's ground truth of ``sequence`` (every method's frames, one pose per stamp), or
    None when ``fault_root`` is no ``ROOT/faults/<name>`` folder or the clean run has none."""
    from vobench.runner import FAULTS_DIR
    from vobench.trajectory import Trajectory

    if fault_root.parent.name != FAULTS_DIR:
        return None
    truths = [formats.read_tum(p) for p in sorted(fault_root.parent.parent.glob(f"*/{sequence}/groundtruth.tum"))]
    if not truths:
        return None
    stamps = np.concatenate([t.timestamps for t in truths])
    poses = np.concatenate([t.poses for t in truths])
    stamps, first = np.unique(stamps, return_index=True)
    return Trajectory(poses[first], stamps)


def _realigned(seq_dir: Path, metrics, truth):
    """``(aligned estimate, matched ground truth)`` of a sequence folder that keeps only
    ``estimate.tum``: matched to ``truth`` as the scoring matched it, then moved by the alignment
    ``sim3`` its ``metrics`` (:class:`~vobench.records.SequenceMetrics`) stored (scale on the
    positions, then ``[R | t]``, as :func:`vobench.trajectory.align`); None when ``truth`` does
    not hold every scored frame at its own stamp."""
    from vobench import geometry
    from vobench.errors import VobenchError
    from vobench.trajectory import associate

    if truth is None or metrics.sim3 is None:
        return None
    try:
        gt, est = associate(truth, formats.read_tum(seq_dir / "estimate.tum"))
    except VobenchError:
        return None
    # only the scoring's own match: every scored frame found at its own stamp (an estimate on
    # another camera's clock, MC-Fusion's fallback, would match the nearest clean frames instead)
    if len(est) != metrics.match.matched or not np.array_equal(gt.timestamps, est.timestamps):
        return None
    scale = float(metrics.scale)
    poses = np.array(est.poses)
    poses[:, :3, 3] *= scale
    poses = np.matmul(geometry.make_poses(metrics.sim3[:3, :3] / scale, metrics.sim3[:3, 3]), poses)
    return est.replace(poses), gt


def plot_trajectories(results_dir, sequence: str, out_path, sample_image=None, sample_label: str | None = None,
                      references: bool = False):
    """Top view (x-y of the world frame, m) of every method's aligned estimate against ground truth
    (dashed black, drawn on top: the longest of the methods' matched ground truths).

    ``sample_image``: an optional (H, W[, 3]) frame shown beside the plot, only together with
    ``sample_label`` (e.g. ``"CAM_FRONT, t = 5.0 s"``): an unlabelled frame is not drawn.
    ``references``: also draw zero-motion and constant-velocity.
    """
    plt = _plt()
    res = sequence_results(results_dir, sequence)
    if not res:
        raise DataError(f"{results_dir}: no results for sequence {sequence}")
    show_image = sample_image is not None and bool(sample_label)
    if show_image:
        fig, axes = plt.subplots(1, 2, figsize=(9, 4.5), squeeze=False, gridspec_kw={"width_ratios": [2, 1]})
    else:
        fig, axes = plt.subplots(1, 1, figsize=(6, 5), squeeze=False)
    ax = axes[0, 0]
    gt = None
    for method, entry in res.items():
        if not _keep(method, references):
            continue
        style = style_of(method)
        if "estimate" not in entry:
            ax.plot([], [], " ", label=f"{style['label']}: {entry['status']}")
            continue
        # the longest ground truth: a method that tracked part of the sequence was scored on part of it
        if gt is None or len(entry["groundtruth"]) > len(gt):
            gt = entry["groundtruth"].positions
        p = entry["estimate"].positions
        ax.plot(p[:, 0], p[:, 1], lw=1.4, **style)
    if gt is not None:
        ax.plot(gt[:, 0], gt[:, 1], **GROUNDTRUTH_STYLE)
        ax.plot(gt[:1, 0], gt[:1, 1], "ko", ms=4, zorder=11)  # the start
    condition = next(iter(res.values())).get("condition")
    ax.set_title(f"{sequence} ({condition})")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if show_image:
        axes[0, 1].imshow(sample_image, cmap="gray" if np.ndim(sample_image) == 2 else None)
        axes[0, 1].set_axis_off()
        axes[0, 1].set_title(sample_label, fontsize=9)
    return _save(fig, out_path)


def plot_error_over_time(results_dir, sequence: str, out_path, references: bool = False):
    """Per-frame RPE (delta 1 frame) of every method along the sequence: translation (m per
    frame) above, rotation (deg per frame, evo's angle_deg) below when the results store it."""
    plt = _plt()
    res = {m: e for m, e in sequence_results(results_dir, sequence).items() if _keep(m, references)}
    panels = [key for key in UNITS if key == "rpe_errors" or any(key in e for e in res.values())]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 3.2 * len(panels)), sharex=True, squeeze=False)
    for ax, key in zip(axes[:, 0], panels):
        for method, entry in res.items():
            if key in entry:
                t = entry["groundtruth"].timestamps
                ax.plot(t[1:1 + len(entry[key])] - t[0], entry[key], lw=1, **style_of(method))
        ax.set_ylabel(UNITS[key])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0, 0].set_title(f"{sequence}: error over time")
    axes[-1, 0].set_xlabel("time since the first frame (s)")
    return _save(fig, out_path)


def error_over_time_frame(results_dir, key: str = "rpe_errors", references: bool = False):
    """Long-form rows ``(method, condition, sequence, time (s since the sequence's first frame), error)``
    of every complete sequence's per-frame errors ``key``; the data of
    :func:`plot_error_over_time_by_condition`."""
    import pandas as pd

    rows = []
    names = sorted({p.parent.name for p in Path(results_dir).glob("*/*/status.json")})
    for name in names:
        for method, entry in sequence_results(results_dir, name).items():
            if key not in entry or not _keep(method, references):
                continue
            t = entry["groundtruth"].timestamps
            e = entry[key]
            rows.append(pd.DataFrame({"method": method, "condition": entry.get("condition") or "unknown",
                                      "sequence": name, "time": t[1:1 + len(e)] - t[0], "error": e}))
    cols = ["method", "condition", "sequence", "time", "error"]
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=cols)


def plot_error_over_time_by_condition(results_dir, out_path, part: str = "trans", bin_s: float = 1.0,
                                      references: bool = False):
    """The summary of every sequence's error over time: one panel per condition, per method the
    mean per-frame RPE in ``bin_s``-second bins of time since the sequence's first frame (line)
    and the 25-75 % band over the frame pairs of the bin; n = sequences of the method there."""
    plt = _plt()
    key = "rpe_rot_errors" if part == "rot" else "rpe_errors"
    frame = error_over_time_frame(results_dir, key, references)
    if frame.empty:
        raise DataError(f"{results_dir}: no complete results to plot")
    conditions = [c for c in (*CONDITIONS, "unknown") if (frame["condition"] == c).any()]
    fig, axes = plt.subplots(1, len(conditions), figsize=(4.2 * len(conditions), 3.6), sharey=True, squeeze=False)
    for ax, cond in zip(axes[0], conditions):
        sub = frame[frame["condition"] == cond]
        for method in ordered(sub["method"].unique()):
            m = sub[sub["method"] == method]
            bins = np.floor(m["time"].to_numpy() / bin_s).astype(int)
            g = m.assign(bin=bins).groupby("bin")["error"]
            centre = (g.mean().index.to_numpy() + 0.5) * bin_s
            style = style_of(method)
            ax.plot(centre, g.mean().to_numpy(), lw=1.4, **{**style, "label": f"{style['label']} "
                                                                          f"(n={m['sequence'].nunique()})"})
            ax.fill_between(centre, g.quantile(0.25).to_numpy(), g.quantile(0.75).to_numpy(),
                            color=style["color"], alpha=0.15, lw=0)
        ax.set_title(cond)
        ax.set_xlabel("time since the first frame (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel(f"mean {UNITS[key]}")
    fig.suptitle(f"{UNITS[key].split(' (')[0]} over time per condition: mean in {bin_s:g} s bins, band 25-75 %",
                 fontsize=10)
    return _save(fig, out_path)


def plot_condition_boxes(results_dir, out_path, part: str = "trans", references: bool = False):
    """Box plots of per-sequence RPE RMSE per method and condition (``part``: ``trans`` in m per
    frame, ``rot`` in deg per frame), each box in its method's colour and labelled with its n."""
    from vobench.tables import load_results

    plt = _plt()
    column = "rpe_rot_rmse" if part == "rot" else "rpe_rmse"
    df = load_results(results_dir)
    df = df[(df["camera"] == "") & (df["status"] == "complete")]
    if column not in df.columns or df.empty:
        raise DataError(f"{results_dir}: no complete results to plot")
    methods = [m for m in ordered(df["method"].unique()) if _keep(m, references)]
    if not methods:
        raise DataError(f"{results_dir}: only reference rows to plot (pass references=True)")
    fig, axes = plt.subplots(1, len(CONDITIONS), figsize=(1.15 * len(methods) * len(CONDITIONS) + 1.5, 4.2),
                             sharey=True, squeeze=False)
    for ax, cond in zip(axes[0], CONDITIONS):
        data = [df[(df["method"] == m) & (df["condition"] == cond)][column].dropna().to_numpy() for m in methods]
        boxes = ax.boxplot([d if len(d) else [np.nan] for d in data], patch_artist=True, widths=0.6,
                           medianprops={"color": "black"})
        for patch, m in zip(boxes["boxes"], methods):
            patch.set_facecolor(style_of(m)["color"])
            patch.set_alpha(0.55)
        ax.set_xticks(np.arange(1, len(methods) + 1),
                      [f"{SHORT_LABELS.get(m, m)}\nn={len(d)}" for m, d in zip(methods, data)],
                      fontsize=8)  # horizontal, two lines: no overlap at 1.1 in per box
        ax.set_title(cond)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].set_ylabel("per-sequence RPE rotation RMSE (deg per frame)" if part == "rot"
                          else "per-sequence RPE RMSE (m per frame)")
    return _save(fig, out_path)


def plot_degradation(results, out_path, references: bool = False, condition: str = "all"):
    """Degradation per method and fault: the ratio of each method's RPE under each fault to its
    clean RPE (translation and rotation panels; :func:`vobench.robustness.summarise_faults` over
    ``condition``), one point per method in its colour with the ratio's 95 % interval, a line at 1
    (no degradation), log scale when the ratios span more than 5x, ``NR`` where the method lost
    every sequence to the fault and ``K lost`` above a ratio over the sequences it kept when it lost
    K others.

    ``results``: a results root with ``faults/`` folders, or a :func:`summarise_faults` frame.
    """
    from vobench.robustness import summarise_faults

    plt = _plt()
    summary = results if not isinstance(results, (str, Path)) else summarise_faults(results)
    s = summary[summary["condition"] == condition]
    methods = [m for m in ordered(s["method"].unique()) if _keep(m, references)]
    faults = list(s["fault"].drop_duplicates())
    if not methods or not faults:
        where = results if isinstance(results, (str, Path)) else "the summary"
        raise DataError(f"{where}: no fault results to plot" + ("" if references else " (references left out)"))
    width = 0.8 / len(methods)  # each method's slot within a fault's group
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 1.0 + 1.1 * len(faults)) * 2, 4.2), squeeze=False)
    for ax, part, label in zip(axes[0], ("trans", "rot"), ("translation", "rotation")):
        x = np.arange(len(faults))
        for i, m in enumerate(methods):
            g = s[(s["part"] == part) & (s["method"] == m)].set_index("fault").reindex(faults)
            pos = x - 0.4 + width * (i + 0.5)
            ratio = g["ratio"].to_numpy(np.float64)
            ok = np.isfinite(ratio)
            lo = np.where(np.isfinite(g["ratio_low"]), ratio - g["ratio_low"], 0.0)
            hi = np.where(np.isfinite(g["ratio_high"]), g["ratio_high"] - ratio, 0.0)
            ax.errorbar(pos[ok], ratio[ok], yerr=np.vstack([lo[ok], hi[ok]]), fmt="o", capsize=3,
                        color=style_of(m)["color"], label=style_of(m)["label"])
            lost = g["n_lost"].fillna(0).to_numpy().astype(int)
            for p in pos[~ok & (lost > 0)]:
                ax.text(p, 1.0, "NR", ha="center", va="bottom", fontsize=7, rotation=90, color=style_of(m)["color"])
            # a ratio over the sequences a method kept says nothing of the ones it lost: say how many
            for p, top, k in zip(pos[ok & (lost > 0)], (ratio + hi)[ok & (lost > 0)], lost[ok & (lost > 0)]):
                ax.annotate(f"{k} lost", (p, top), xytext=(0, 3), textcoords="offset points", ha="center",
                            va="bottom", fontsize=7, rotation=90, color=style_of(m)["color"])
        ax.axhline(1.0, color="black", linewidth=1.0)
        shown = s[(s["part"] == part) & s["method"].isin(methods)][["ratio", "ratio_low", "ratio_high"]].to_numpy(
            np.float64)
        shown = shown[np.isfinite(shown) & (shown > 0)]
        if len(shown) and shown.max() / shown.min() > 5:  # a collapse next to a 10 % change: log scale
            from matplotlib.ticker import ScalarFormatter

            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(ScalarFormatter())
        ax.set_xticks(x, faults, rotation=20, ha="right", fontsize=8)
        ax.set_ylabel(f"RPE {label}: under fault / clean")
        ax.set_title(f"{label} ({condition}; 95 % CI)")
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].legend(fontsize=8)
    return _save(fig, out_path)


def plot_fault_frames(sequence, faults, out_path, camera: str | None = None, frames: int = 4):
    """A faulted sequence's frames next to the clean ones: ``frames`` frames spread over the
    sequence of ``camera`` (default: the default camera; for a camera the faults removed, its
    clean frames over a "missing" label), each labelled with its time since the first frame.

    ``faults``: a :class:`vobench.faults.FaultSet` or spec strings.
    """
    from vobench.faults import apply_faults, parse_faults

    plt = _plt()
    faults = parse_faults(faults)
    view = apply_faults(sequence, faults)
    channel = camera or sequence.default_camera
    clean = sequence.camera(channel)
    picks = np.unique(np.linspace(0, len(clean) - 1, frames).round().astype(int))
    fig, axes = plt.subplots(2, len(picks), figsize=(2.6 * len(picks), 3.6), squeeze=False)
    faulted = view.cameras.get(channel)
    t0 = clean.timestamps[0]
    for j, k in enumerate(picks):
        axes[0, j].imshow(clean.image(int(k)))
        axes[0, j].set_title(f"clean, t = {clean.timestamps[k] - t0:.1f} s", fontsize=8)
        ax = axes[1, j]
        if faulted is None:
            ax.text(0.5, 0.5, "camera missing", ha="center", va="center", transform=ax.transAxes)
        else:  # the faulted frame nearest in true time (dropped frames are gone)
            i = int(np.argmin(np.abs(faulted.true_timestamps - clean.timestamps[k])))
            ax.imshow(faulted.image(i))
            ax.set_title(f"faulted, t = {faulted.true_timestamps[i] - t0:.1f} s", fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{sequence.name} {channel}: {faults.spec}", fontsize=9)
    return _save(fig, out_path)


def plot_calibration(results_dir, out_path, method: str = "mcfusion"):
    """Per camera: empirical coverage of the moment-matched Gaussian's 1-sigma / 2-sigma intervals
    (mean over the 6 dimensions) and of the 6-D Mahalanobis regions, against the nominal levels."""
    from vobench.mcfusion.calibration import P_1SIGMA, P_2SIGMA, calibration_frame, summarise_calibration

    plt = _plt()
    frame = calibration_frame(results_dir, method)
    if frame.empty:
        raise DataError(f"{results_dir}: no {method} calibration figures (run `vobench run --method {method}`)")
    table = summarise_calibration(frame, by=("camera",))
    x = np.arange(len(table))
    fig, ax = plt.subplots(figsize=(9, 4))
    for k, (col, label) in enumerate((("coverage_1sigma", "1σ per dim"), ("coverage_2sigma", "2σ per dim"),
                                      ("mahalanobis_1sigma", "1σ 6-D"), ("mahalanobis_2sigma", "2σ 6-D"))):
        ax.bar(x + (k - 1.5) * 0.2, table[col], width=0.2, label=label)
    ax.axhline(P_1SIGMA, color="k", ls="--", lw=1)
    ax.axhline(P_2SIGMA, color="k", ls=":", lw=1)
    ax.set_xticks(x, [c.replace("CAM_", "") for c in table["camera"]], rotation=20)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("empirical coverage")
    ax.set_title(f"{method}: calibration of each camera's MDN (dashed/dotted: nominal 68.3 % / 95.4 %)")
    ax.legend(fontsize=8, ncol=4)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, out_path)


def _save(fig, out_path):
    plt = _plt()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    paths = []
    for suffix in (".png", ".pdf"):
        target = out_path.with_suffix(suffix)
        tmp = target.with_name(f".{target.stem}.tmp{suffix}")
        fig.savefig(tmp, dpi=120)
        tmp.replace(target)
        paths.append(target)
    plt.close(fig)
    return paths


def sample_frame(dataset, name: str):
    """The middle frame of sequence ``name``'s default camera and its label ``"CAM_FRONT, t = 5.0 s"``
    (time since the stream's first frame); ``(None, None)`` when it cannot be read."""
    try:
        stream = dataset.sequence(name).camera()
        k = len(stream) // 2
        return stream.image(k), f"{stream.channel}, t = {stream.timestamps[k] - stream.timestamps[0]:.1f} s"
    except Exception:  # noqa: BLE001 - a missing frame must not stop the plots
        return None, None


def plot_all(results_dir, out_dir, data=None, sequences=None, references: bool = False) -> list:
    """Every figure: per sequence trajectories (+ a labelled sample frame when ``data`` is given)
    and error over time, the error over time per condition (summary), the per-condition box plots.
    ``references``: include zero-motion and constant-velocity; results that hold nothing but those
    reference rows (a reference-only benchmark) draw them whatever ``references`` says, since
    there is nothing else to draw. Returns the written paths.

    Results the tables refuse (unfinished, of another key, of several datasets:
    :func:`vobench.tables.load_results`) are refused before any figure is drawn."""
    from vobench.tables import load_results

    results_dir, out_dir = Path(results_dir), Path(out_dir)
    rows = load_results(results_dir)  # the checks of the tables, before any figure (the box plots read it anyway)
    methods = set(rows["method"]) if len(rows) else set()
    if methods and methods <= set(REFERENCE_METHODS):
        references = True  # only reference rows: left out, they would leave every figure empty
    names = sorted({p.parent.name for p in results_dir.glob("*/*/status.json")})
    if sequences:
        names = [n for n in names if n in set(sequences)]
    dataset = None
    if data is not None:
        from vobench.data import open_dataset

        dataset = open_dataset(data)
    written = []
    for name in names:
        image, label = sample_frame(dataset, name) if dataset is not None else (None, None)
        written += plot_trajectories(results_dir, name, out_dir / f"trajectory_{name}", image, label, references)
        written += plot_error_over_time(results_dir, name, out_dir / f"error_{name}", references)
    written += plot_error_over_time_by_condition(results_dir, out_dir / "rpe_over_time_by_condition",
                                                 references=references)
    written += plot_condition_boxes(results_dir, out_dir / "rpe_by_condition", references=references)
    try:
        written += plot_condition_boxes(results_dir, out_dir / "rpe_rot_by_condition", part="rot",
                                        references=references)
        written += plot_error_over_time_by_condition(results_dir, out_dir / "rpe_rot_over_time_by_condition",
                                                     part="rot", references=references)
    except DataError:
        pass  # results written before the rotation RPE was stored
    if list(results_dir.glob("mcfusion/*/status.json")):
        written += plot_calibration(results_dir, out_dir / "calibration_mcfusion")
    return written
