"""Figures from stored results: trajectories (top view, like the paper's Fig. 3), error over time
(translation and rotation panels), per-condition box plots (translation and rotation RPE). Reads
the files :mod:`vobench.runner` writes; draws with matplotlib (Agg).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vobench import formats
from vobench.data.base import CONDITIONS
from vobench.errors import DataError
from vobench.method_api import Status
from vobench.records import read_metrics

__all__ = ["sequence_results", "plot_trajectories", "plot_error_over_time", "plot_condition_boxes",
           "plot_calibration", "plot_all"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def sequence_results(results_dir, sequence: str) -> dict:
    """method -> {"status", "estimate" (aligned, as scored), "groundtruth", "rpe_errors",
    "rpe_rot_errors" (deg, when stored), "condition"} for one sequence; methods without a complete
    result carry only their status."""
    out = {}
    for seq_dir in sorted(Path(results_dir).glob(f"*/{sequence}")):
        status_path = seq_dir / "status.json"
        if not status_path.is_file():
            continue
        status = json.loads(status_path.read_text())
        entry = {"status": status.get("status"), "condition": status.get("condition"), "reason": status.get("reason", "")}
        if status.get("status") == Status.COMPLETE and (seq_dir / "estimate_aligned.tum").is_file():
            entry["estimate"] = formats.read_tum(seq_dir / "estimate_aligned.tum")
            entry["groundtruth"] = formats.read_tum(seq_dir / "groundtruth.tum")
            metrics = read_metrics(seq_dir / "metrics.json")
            if metrics.rpe is not None:
                entry["rpe_errors"] = metrics.rpe.errors
            if metrics.rpe_rot is not None:
                entry["rpe_rot_errors"] = metrics.rpe_rot.errors
            entry["frames_matched"], entry["frames_expected"] = metrics.match.matched, metrics.match.expected
        out[seq_dir.parent.name] = entry
    return out


def plot_trajectories(results_dir, sequence: str, out_path, sample_image=None):
    """Top view (x-y of the world frame) of every method's aligned estimate against ground truth.

    ``sample_image``: an optional (H, W[, 3]) frame shown beside the plot.
    """
    plt = _plt()
    res = sequence_results(results_dir, sequence)
    if not res:
        raise DataError(f"{results_dir}: no results for sequence {sequence}")
    ncols = 2 if sample_image is not None else 1
    fig, axes = plt.subplots(1, ncols, figsize=(6 * ncols, 5), squeeze=False)
    ax = axes[0, 0]
    gt_drawn = False
    for method, entry in res.items():
        if "estimate" not in entry:
            ax.plot([], [], " ", label=f"{method}: {entry['status']}")
            continue
        if not gt_drawn:
            gt = entry["groundtruth"].positions
            ax.plot(gt[:, 0], gt[:, 1], "k-", lw=2.5, label="ground truth")
            gt_drawn = True
        p = entry["estimate"].positions
        ax.plot(p[:, 0], p[:, 1], "-", lw=1.3, label=method)
    condition = next(iter(res.values())).get("condition")
    ax.set_title(f"{sequence} ({condition})")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if sample_image is not None:
        axes[0, 1].imshow(sample_image, cmap="gray" if np.ndim(sample_image) == 2 else None)
        axes[0, 1].set_axis_off()
        axes[0, 1].set_title("sample frame")
    return _save(fig, out_path)


def plot_error_over_time(results_dir, sequence: str, out_path):
    """Per-frame RPE (delta 1 frame) of every method along the sequence: translation (m) above,
    rotation (deg, evo's angle_deg) below when the results store it."""
    plt = _plt()
    res = sequence_results(results_dir, sequence)
    panels = [("rpe_errors", "RPE translation (m)")]
    if any("rpe_rot_errors" in e for e in res.values()):
        panels.append(("rpe_rot_errors", "RPE rotation (deg)"))
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 3.5 * len(panels)), sharex=True, squeeze=False)
    for ax, (key, label) in zip(axes[:, 0], panels):
        for method, entry in res.items():
            if key in entry:
                t = entry["groundtruth"].timestamps
                ax.plot(t[1:1 + len(entry[key])] - t[0], entry[key], lw=1, label=method)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0, 0].set_title(f"{sequence}: error over time")
    axes[-1, 0].set_xlabel("time (s)")
    return _save(fig, out_path)


def plot_condition_boxes(results_dir, out_path, part: str = "trans"):
    """Box plots of per-sequence RPE RMSE per method and condition (``part``: ``trans`` in m,
    ``rot`` in deg)."""
    from vobench.tables import load_results

    plt = _plt()
    column = "rpe_rot_rmse" if part == "rot" else "rpe_rmse"
    df = load_results(results_dir)
    df = df[(df["camera"] == "") & (df["status"] == "complete")]
    if column not in df.columns or df.empty:
        raise DataError(f"{results_dir}: no complete results to plot")
    methods = list(df["method"].unique())
    fig, axes = plt.subplots(1, len(CONDITIONS), figsize=(4 * len(CONDITIONS), 4), sharey=True)
    for ax, cond in zip(axes, CONDITIONS):
        data = [df[(df["method"] == m) & (df["condition"] == cond)][column].dropna().to_numpy() for m in methods]
        ax.boxplot([d if len(d) else [np.nan] for d in data], tick_labels=methods)
        ax.set_title(cond)
        ax.tick_params(axis="x", rotation=30)
        ax.grid(alpha=0.3, axis="y")
    axes[0].set_ylabel("per-sequence RPE rotation RMSE (deg)" if part == "rot" else "per-sequence RPE RMSE (m)")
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


def plot_all(results_dir, out_dir, data=None, sequences=None) -> list:
    """Every figure: per sequence trajectories (+ a sample frame when ``data`` is given) and error
    over time, plus the per-condition box plots. Returns the written paths."""
    results_dir, out_dir = Path(results_dir), Path(out_dir)
    names = sorted({p.parent.name for p in results_dir.glob("*/*/status.json")})
    if sequences:
        names = [n for n in names if n in set(sequences)]
    dataset = None
    if data is not None:
        from vobench.data import open_dataset

        dataset = open_dataset(data)
    written = []
    for name in names:
        image = None
        if dataset is not None:
            try:
                stream = dataset.sequence(name).camera()
                image = stream.image(len(stream) // 2)
            except Exception:  # noqa: BLE001 - a missing frame must not stop the plots
                image = None
        written += plot_trajectories(results_dir, name, out_dir / f"trajectory_{name}", image)
        written += plot_error_over_time(results_dir, name, out_dir / f"error_{name}")
    written += plot_condition_boxes(results_dir, out_dir / "rpe_by_condition")
    try:
        written += plot_condition_boxes(results_dir, out_dir / "rpe_rot_by_condition", part="rot")
    except DataError:
        pass  # results written before the rotation RPE was stored
    if list(results_dir.glob("mcfusion/*/status.json")):
        written += plot_calibration(results_dir, out_dir / "calibration_mcfusion")
    return written
