"""The paper's tables from stored results (see :mod:`vobench.runner` for the layout).

Table II (``by="condition"``): methods x conditions (day, rain, night, all), each cell
``RMSE / Max / Mean +- std`` of the per-frame translation RPE (delta 1 frame, metres), ``NR`` where
a method has no result, with the count of sequences that gave none.
Table I (``by="camera"``): each camera's own estimate of a multi-camera method next to the fused one.

Aggregation over sequences (``aggregate``):

* ``sequence`` (default, the paper's): each statistic (RMSE, Max, Mean, Std) is computed per
  sequence by the evaluator and then averaged over the sequences of the cell.
* ``pooled``: the per-pair errors of all sequences of the cell are concatenated and the
  statistics computed once over them (long sequences weigh more).

Sequences without a result are excluded from the numbers and counted apart: ``n_nr`` (``NR``:
the method's own rule said "no result", e.g. ORB lost tracking; also unfinished ones with
``allow_incomplete``) and ``n_failed`` (``failed``: the run crashed or its output was refused;
the reason is in its ``status.json``). A crash is never an NR.

Each cell prints its numbers with the decimals its headline number (RMSE; KITTI: t_rel) needs
for at least 2 significant digits, and at least 3 (KITTI: 2): 0.077 / 0.531, 0.0084 / 0.0213,
so small errors (KITTI's millimetres per frame) keep their precision.

Every cell carries the number of sequences it averages (``n_sequences``) and a 95 % confidence
interval of its headline number (RMSE; KITTI: t_rel), ``ci_low`` / ``ci_high``, from
:mod:`vobench.stats`: a seeded percentile bootstrap over the cell's sequences (``sequence``
aggregation), or a block bootstrap over sequences of the pooled frame pairs (``pooled``).
``part="rot"`` gives the rotation RPE (degrees per frame, evo's ``angle_deg`` relation) stored by
the evaluator next to the translation RPE.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from vobench import stats
from vobench.data.base import CONDITIONS
from vobench.errors import ConfigError, DataError
from vobench.method_api import Status
from vobench.records import (
    MIN_COVERAGE,
    CameraMetrics,
    SequenceMetrics,
    read_metrics,
    read_run_file,
    read_status_file,
)
from vobench.style import METHOD_ORDER, ordered

__all__ = [
    "METRICS",
    "AGGREGATES",
    "CSV_COLUMNS",
    "KITTI_CSV_COLUMNS",
    "KITTI_KEYS",
    "csv_columns",
    "load_results",
    "check_one_dataset",
    "summarise",
    "format_table",
    "SCALE_NOTES",
    "alignments_of",
    "static_dropped_of",
    "frame_to_markdown",
    "PARTS",
    "metric_prefix",
    "matching_note",
]

METRICS = ("rpe", "ape", "kitti")
AGGREGATES = ("sequence", "pooled")
PARTS = ("trans", "rot")
CSV_COLUMNS = ["method", "condition", "camera", "n_sequences", "n_nr", "n_failed", "rmse", "max", "mean", "std",
               "ci_low", "ci_high"]
_STAT_KEYS = ("rmse", "max", "mean", "std")
#: KITTI's own statistics, named with their units: mean t_rel (%) and mean r_rel (deg/100 m) over
#: the cell's sequences; a KITTI row leaves the RPE/APE statistics empty and vice versa
KITTI_KEYS = ("t_rel_pct", "r_rel_deg_per_100m")
#: the long-form CSV of ``--metric kitti``: ``ci_low`` / ``ci_high`` bound ``t_rel_pct``
KITTI_CSV_COLUMNS = [*CSV_COLUMNS[:6], *KITTI_KEYS, "ci_low", "ci_high"]


def csv_columns(metric: str) -> list[str]:
    """The CSV columns of a :func:`summarise` table of ``metric`` (KITTI has its own statistics)."""
    return KITTI_CSV_COLUMNS if metric == "kitti" else CSV_COLUMNS

#: how each alignment handles scale, for the footnote
SCALE_NOTES = {
    "sim3": "monocular, up to scale: Sim(3) Umeyama alignment of the whole estimate to ground truth before scoring",
    "se3": "SE(3) alignment before scoring",
    "none": "metric scale predicted by the method, no alignment",
}
_METHOD_ORDER = METHOD_ORDER  # the one order of every table and figure (vobench.style)


def load_results(results_dir, allow_incomplete: bool = False) -> pd.DataFrame:
    """One row per (method, sequence, camera) found under ``results_dir``.

    Columns: method, sequence, condition, camera ('' = the method's own/fused estimate), status,
    alignment, and for each metric the statistics (``rpe_rmse``, ``rpe_max``, ...), the per-pair
    errors (``rpe_errors``, ``ape_errors``) and KITTI ``kitti_t_rel`` / ``kitti_r_rel`` when available,
    and the dataset the row was made on (``data`` folder, ``data_sha256``; None without a key).

    Results of more than one dataset are refused (DataError naming the methods and datasets;
    :func:`check_one_dataset`), ``allow_incomplete`` or not.

    A method folder's ``run.json`` says which sequences it must hold and (``key``, written since
    results are keyed) what made them. A sequence it expects that is unfinished or missing, or a
    result of another key, makes this raise DataError naming them, unless ``allow_incomplete``:
    then each becomes a row with status ``incomplete`` (counted, never averaged, in its cell; its
    condition from ``run.json``).
    """
    root = Path(results_dir)
    if not root.is_dir():
        raise DataError(f"{root}: results folder not found (run `vobench run` first)")
    rows = []
    problems = []  # (method folder, sequence, what is wrong)
    seen = set()
    for status_path in sorted(root.glob("*/*/status.json")):
        seq_dir = status_path.parent
        status = read_status_file(status_path)
        seen.add((seq_dir.parent.name, seq_dir.name))
        key = status.get("key") or {}
        base = {
            "method": str(status.get("method", seq_dir.parent.name)),
            "sequence": str(status.get("sequence", seq_dir.name)),
            "condition": status.get("condition") or "unknown",
            "status": status.get("status", Status.FAILED.value),
            "alignment": status.get("alignment", "none"),
            "data": key.get("data"), "data_sha256": key.get("data_sha256"),
        }
        if base["status"] == Status.COMPLETE and (seq_dir / "metrics.json").is_file():
            record = read_metrics(seq_dir / "metrics.json")
            rows.append({**base, "camera": "", **_flatten(record)})
            for channel, cam_metrics in record.cameras.items():
                rows.append({**base, "camera": channel, **_flatten(cam_metrics)})
        else:
            if base["status"] == Status.COMPLETE:
                base["status"] = "no ground truth"
            rows.append({**base, "camera": ""})
    for run_path in sorted(root.glob("*/run.json")):
        method_dir = run_path.parent
        run = read_run_file(run_path)
        key = run.get("key")
        conditions = run.get("conditions") or {}
        for name in run.get("sequences") or []:
            if (method_dir.name, name) not in seen:
                problems.append((method_dir, name, "unfinished or missing (no status.json)",
                                 conditions.get(name, "unknown"), key or {}))
                continue
            if key is None:
                continue  # results of an older vobench: no key to compare
            st = read_status_file(method_dir / name / "status.json")
            if st.get("key") != key:
                diff = [k for k in sorted(set(key) | set(st.get("key") or {}))
                        if (st.get("key") or {}).get(k) != key.get(k)]
                problems.append((method_dir, name, f"made with another {'/'.join(diff) or 'key'} than run.json "
                                 f"describes (see run.json 'kept')", st.get("condition") or "unknown", key))
    check_one_dataset(rows + [{"method": m.name, "data": k.get("data"), "data_sha256": k.get("data_sha256")}
                              for m, _, _, _, k in problems], root)
    if problems and not allow_incomplete:
        method_dir, name, why, _, _ = problems[0]
        more = f" (and {len(problems) - 1} more: " + ", ".join(f"{m.name}/{n}" for m, n, _, _, _ in problems[1:6]) + \
            (", ..." if len(problems) > 6 else "") + ")" if len(problems) > 1 else ""
        raise DataError(f"{method_dir / name}: expected by {method_dir / 'run.json'} but {why}{more}; finish the run "
                        f"(rerun `vobench run` with the same arguments) or pass --allow-incomplete")
    for method_dir, name, why, condition, key in problems:
        rows = [r for r in rows if not (r["method"] == method_dir.name and r["sequence"] == name)]
        rows.append({"method": method_dir.name, "sequence": name, "condition": condition, "status": "incomplete",
                     "alignment": "none", "camera": "", "incomplete_reason": why, "data": key.get("data"),
                     "data_sha256": key.get("data_sha256")})
    columns = ["method", "sequence", "condition", "camera", "status", "alignment"]
    return pd.DataFrame(rows, columns=None if rows else columns)


def check_one_dataset(rows, where) -> None:
    """Refuse results of more than one dataset (``rows``: :func:`load_results` rows or dicts with
    ``method``, ``data``, ``data_sha256``, from the results' keys) in one table or comparison.

    Datasets are told apart by ``data_sha256`` (the hash of their tables / manifests, see
    :func:`vobench.runner.data_identity`): the same content at another path (a copy, another
    checkout) is the same dataset; results without a key (an older vobench) cannot be told and
    are not compared.

    Raises:
        DataError: one line naming each dataset (folder and hash) and the methods run on it.
    """
    records = rows.to_dict("records") if isinstance(rows, pd.DataFrame) else rows
    found: dict = {}  # sha -> folder -> methods
    for r in records:
        sha = r.get("data_sha256")
        if isinstance(sha, str) and sha:
            found.setdefault(sha, {}).setdefault(str(r.get("data")), set()).add(str(r["method"]))
    if len(found) < 2:
        return
    parts = [f"{', '.join(ordered(methods))} on {folder} (data {sha[:12]})"
             for sha, folders in found.items() for folder, methods in folders.items()]
    raise DataError(f"{where}: results of {len(found)} different datasets, which one table or comparison cannot "
                    f"mix: {'; '.join(parts)}; rerun them on one dataset (vobench run --rerun --data ...) or keep "
                    "each dataset's results under its own --out")


def _flatten(record: SequenceMetrics | CameraMetrics) -> dict:
    """One :func:`load_results` row's metric columns from a record: ``<metric>_<stat>``,
    ``<metric>_errors``, ``kitti_t_rel`` / ``kitti_r_rel`` (when available) and the frame counts
    ``frames_matched`` / ``frames_expected``."""
    out = {}
    for key in ("rpe", "rpe_rot", "ape"):
        block = getattr(record, key)
        if block is not None:
            for stat in _STAT_KEYS:
                out[f"{key}_{stat}"] = getattr(block, stat)
            out[f"{key}_errors"] = block.errors
    kitti = getattr(record, "kitti", None)
    if kitti is not None and kitti.t_rel is not None:
        out["kitti_t_rel"] = kitti.t_rel
        if kitti.r_rel is not None:
            out["kitti_r_rel"] = kitti.r_rel
    out["frames_matched"], out["frames_expected"] = record.match.matched, record.match.expected
    return out


def matching_note(rows: pd.DataFrame) -> str | None:
    """Footnote of how many ground-truth frames the scored estimates matched, per method (from
    the records' ``n_matched`` / ``n_groundtruth``); None when no row records them."""
    if rows.empty or "frames_matched" not in rows.columns:
        return None
    whole = rows[(rows["camera"] == "") & (rows["status"] == Status.COMPLETE)].dropna(subset=["frames_matched"])
    if whole.empty:
        return None
    parts, full = [], []
    for method in sorted(whole["method"].unique(), key=_method_key):
        m = whole[whole["method"] == method]
        matched, expected = int(m["frames_matched"].sum()), int(m["frames_expected"].sum())
        short = m[m["frames_matched"] < m["frames_expected"]]
        if short.empty:
            full.append(f"{method} ({expected:,})")
            continue
        low = short.assign(c=short["frames_matched"] / short["frames_expected"]).sort_values("c").iloc[0]
        parts.append(f"{method} {matched:,} of {expected:,} ({len(short)} sequence(s) partly, lowest {low['sequence']} "
                     f"{int(low['frames_matched'])} of {int(low['frames_expected'])})")
    if full:
        parts.append("every frame: " + ", ".join(full))
    return ("Matching: estimate poses matched by timestamp to the ground-truth frames, summed over the sequences: "
            + "; ".join(parts) + f"; a sequence matching under {MIN_COVERAGE:.0%} of its frames is failed.")


def _method_key(m: str):
    return (_METHOD_ORDER.index(m) if m in _METHOD_ORDER else 99, m)


def metric_prefix(metric: str, part: str = "trans") -> str:
    """Column prefix of a metric's part in :func:`load_results` rows (``rpe``, ``rpe_rot``, ``ape``).

    Raises:
        ConfigError: an unknown part, or a rotation part the evaluator does not store (APE, KITTI:
            KITTI's r_rel is in its cell already).
    """
    if part not in PARTS:
        raise ConfigError(f"unknown part {part!r}; expected trans or rot")
    if part == "rot" and metric != "rpe":
        raise ConfigError(f"--part rot is available for --metric rpe only (got {metric}; KITTI cells hold r_rel)")
    return "rpe_rot" if part == "rot" else metric


def _cell(group: pd.DataFrame, metric: str, aggregate: str, prefix: str | None = None, ci: dict | None = None) -> dict:
    prefix = prefix or metric
    ci = ci or {}
    done = group[group["status"] == "complete"]
    key = "kitti_t_rel" if metric == "kitti" else f"{prefix}_rmse"
    done = done.dropna(subset=[key]) if key in done.columns else done.iloc[0:0]
    n_failed = int((group["status"] == "failed").sum())
    out = {"n_sequences": int(len(done)), "n_nr": int((group["status"] != "complete").sum()) - n_failed,
           "n_failed": n_failed}
    if len(done) == 0:
        # complete sequences without a value: the metric is undefined there (KITTI: path < 100 m)
        n_undefined = int((group["status"] == "complete").sum())
        return {**out, **{k: np.nan for k in (*_STAT_KEYS, *KITTI_KEYS)}, "ci_low": np.nan, "ci_high": np.nan,
                "n_undefined": n_undefined}
    if metric == "kitti":
        # t_rel (%) and r_rel (deg/100 m) averaged over sequences, in their own columns
        iv = stats.bootstrap_mean(done["kitti_t_rel"].to_numpy(np.float64), **ci)
        return {**out, "t_rel_pct": float(done["kitti_t_rel"].mean()),
                "r_rel_deg_per_100m": float(done["kitti_r_rel"].mean()), "ci_low": iv.low, "ci_high": iv.high}
    if aggregate == "pooled":
        errors = np.concatenate(list(done[f"{prefix}_errors"]))
        iv = stats.block_bootstrap_pooled(list(done[f"{prefix}_errors"]), **ci).rmse
        return {**out, "rmse": float(np.sqrt(np.mean(errors**2))), "max": float(errors.max()),
                "mean": float(errors.mean()), "std": float(errors.std()), "ci_low": iv.low, "ci_high": iv.high}
    iv = stats.bootstrap_mean(done[f"{prefix}_rmse"].to_numpy(np.float64), **ci)
    return {**out, **{k: float(done[f"{prefix}_{k}"].mean()) for k in _STAT_KEYS}, "ci_low": iv.low, "ci_high": iv.high}


def summarise(results, metric: str = "rpe", by: str = "condition", split: str = "all",
              aggregate: str = "sequence", part: str = "trans", level: float = stats.DEFAULT_LEVEL,
              resamples: int = stats.DEFAULT_RESAMPLES, seed: int = stats.DEFAULT_SEED) -> pd.DataFrame:
    """Long-form table rows with :data:`CSV_COLUMNS` and :data:`KITTI_KEYS` (the columns of the other
    metric kind empty); ``ci_low`` / ``ci_high`` bound the RMSE (KITTI: t_rel) at ``level``
    (bootstrap settings in ``frame.attrs["ci"]``).

    Args:
        results: a results folder or the frame from :func:`load_results`.
        metric: ``rpe`` (translation, m per frame), ``ape`` (translation, m) or ``kitti``.
        by: ``condition`` (rows per method x condition, plus ``all``) or ``camera`` (rows per
            method x camera over the selected split; camera '' is the fused/whole-method row).
        split: ``all`` or one condition (``day``, ``rain``, ``night``) to restrict to.
        aggregate: ``sequence`` (paper) or ``pooled``; see the module docstring.
        part: ``trans`` (translation) or ``rot`` (rotation RPE, degrees per frame; ``rpe`` only).
        level, resamples, seed: of the bootstrap intervals (:mod:`vobench.stats`).
    """
    if metric not in METRICS:
        raise ConfigError(f"unknown metric {metric!r}; expected one of {', '.join(METRICS)}")
    if aggregate not in AGGREGATES:
        raise ConfigError(f"unknown aggregate {aggregate!r}; expected one of {', '.join(AGGREGATES)}")
    if by not in ("condition", "camera"):
        raise ConfigError(f"unknown grouping {by!r}; expected condition or camera")
    if split not in ("all", *CONDITIONS):
        raise ConfigError(f"unknown split {split!r}; expected all, {', '.join(CONDITIONS)}")
    prefix = metric_prefix(metric, part)
    ci = {"level": float(level), "resamples": int(resamples), "seed": int(seed)}
    df = results if isinstance(results, pd.DataFrame) else load_results(results)
    if df.empty:
        raise DataError("no results found")
    if split != "all":
        df = df[df["condition"] == split]
    methods = ordered(df["method"].unique())
    rows = []
    for method in methods:
        mdf = df[df["method"] == method]
        if by == "condition":
            whole = mdf[mdf["camera"] == ""]
            conditions = [split] if split != "all" else [*CONDITIONS, "all"]
            for cond in conditions:
                group = whole if cond == "all" else whole[whole["condition"] == cond]
                if len(group) == 0:
                    continue
                rows.append({"method": method, "condition": cond, "camera": "",
                             **_cell(group, metric, aggregate, prefix, ci)})
        else:
            cameras = sorted(c for c in mdf["camera"].unique() if c)
            if not cameras:
                continue
            for cam in [*cameras, ""]:
                group = mdf[mdf["camera"] == cam]
                rows.append({"method": method, "condition": split, "camera": cam,
                             **_cell(group, metric, aggregate, prefix, ci)})
    frame = (pd.DataFrame(rows, columns=CSV_COLUMNS + [*KITTI_KEYS, "n_undefined"])
             .fillna({"n_undefined": 0, "n_failed": 0}))
    frame.attrs["ci"] = {**ci, "over": "sequences", "aggregate": aggregate, "metric": metric, "part": part}
    return frame


def decimals_for(value, min_decimals: int = 3) -> int:
    """Decimals that print ``value`` with at least ``min_decimals`` decimals and at least 2
    significant digits (0.531 -> 3, 0.077 -> 3, 0.0084 -> 4, 0.00061 -> 5); at most 9."""
    if not np.isfinite(value) or value == 0:
        return min_decimals
    return min(9, max(min_decimals, 1 - int(np.floor(np.log10(abs(value))))))


def fmt_number(value, min_decimals: int = 3, decimals: int | None = None) -> str:
    """``value`` with ``decimals`` decimals, by default :func:`decimals_for` ``value`` (10.19 ->
    '10.190', 0.0084 -> '0.0084'); 'nan' for a missing value."""
    if not np.isfinite(value):
        return "nan"
    return f"{value:.{decimals_for(value, min_decimals) if decimals is None else decimals}f}"


def _fmt_interval(low, high, decimals: int) -> str:
    if not (np.isfinite(low) and np.isfinite(high)):
        return "[n/a]"
    return f"[{low:.{decimals}f}, {high:.{decimals}f}]"


def _missing_counts(row) -> str:
    """``1 NR, 2 failed`` (the parts that are not zero)."""
    parts = [f"{int(row[k])} {label}" for k, label in (("n_nr", "NR"), ("n_failed", "failed")) if row.get(k, 0)]
    return ", ".join(parts)


def _fmt_cell(row, metric: str) -> str:
    if row["n_sequences"] == 0 and row.get("n_undefined", 0):
        return "n/a (path < 100 m)" if metric == "kitti" else "n/a"
    if row["n_sequences"] == 0:
        n_nr, n_failed = int(row["n_nr"]), int(row.get("n_failed", 0))
        if n_failed and not n_nr:
            return f"failed ({n_failed})"
        return f"NR ({n_nr}" + (f"; {n_failed} failed)" if n_failed else ")") if n_nr else "NR"
    # one number of decimals per cell, fitted to its headline number (RMSE; KITTI: t_rel), so the
    # cell's numbers line up and float noise (a std of 1e-18) does not print 9 decimals
    if metric == "kitti":
        d = decimals_for(row["t_rel_pct"], 2)
        text = (f"{fmt_number(row['t_rel_pct'], decimals=d)} {_fmt_interval(row['ci_low'], row['ci_high'], d)} % / "
                f"{fmt_number(row['r_rel_deg_per_100m'], 2)} deg/100m")
    else:
        d = decimals_for(row["rmse"], 3)
        text = (f"{fmt_number(row['rmse'], decimals=d)} {_fmt_interval(row['ci_low'], row['ci_high'], d)} / "
                + " / ".join([fmt_number(row["max"], decimals=d),
                              f"{fmt_number(row['mean'], decimals=d)}±{fmt_number(row['std'], decimals=d)}"]))
    missing = _missing_counts(row)
    text += f" (n={int(row['n_sequences'])}" + (f", {missing})" if missing else ")")
    return text


def format_table(summary: pd.DataFrame, fmt: str = "md", metric: str = "rpe", alignments: dict | None = None,
                 aggregate: str = "sequence", part: str = "trans", static_dropped: dict | None = None,
                 matching: str | None = None) -> str:
    """Render :func:`summarise` rows as Markdown (``md``), LaTeX (``latex``) or long-form ``csv``.

    ``matching``: the footnote of matched / expected frames (:func:`matching_note`), or None.

    ``static_dropped``: method -> names of the static sequences its run dropped (from
    :func:`static_dropped_of`; None: not stated), for the footnote.
    """
    if fmt == "csv":
        columns = csv_columns(summary.attrs.get("ci", {}).get("metric", metric))
        return summary.to_csv(index=False, columns=columns, float_format="%.6g")
    if fmt not in ("md", "latex"):
        raise ConfigError(f"unknown format {fmt!r}; expected md, latex or csv")
    by_camera = (summary["camera"] != "").any()
    if by_camera:
        summary = summary.assign(row=summary["method"] + " " + summary["camera"].replace("", "FUSED"))
        wide = summary.assign(cell=summary.apply(_fmt_cell, axis=1, metric=metric)).pivot(
            index="row", columns="condition", values="cell")
        wide = wide.reindex(summary["row"].drop_duplicates())
    else:
        wide = summary.assign(cell=summary.apply(_fmt_cell, axis=1, metric=metric)).pivot(
            index="method", columns="condition", values="cell")
        wide = wide.reindex(summary["method"].drop_duplicates())
        wide = wide[[c for c in (*CONDITIONS, "all") if c in wide.columns]]
    wide = wide.fillna("–")
    unit = {"rpe": "RPE translation (m per frame, delta 1 frame)",
            "ape": "APE translation (m; methods without Sim(3) are compared after aligning their first pose, "
                   "evo's --align_origin)",
            "kitti": "KITTI t_rel (%) / r_rel (deg/100 m)"}[metric]
    if part == "rot":
        unit = "RPE rotation (deg per frame, delta 1 frame; evo's angle_deg relation)"
    max_name = "mean of per-sequence Max" if aggregate == "sequence" else "Max over all pairs"
    head = (f"RMSE [95 % CI] / {max_name} / Mean±std (n = sequences)" if metric != "kitti"
            else "t_rel (%) [95 % CI] / r_rel (deg/100 m) (n = sequences)")
    notes = [f"{unit}; cells: {head}."]
    ci = summary.attrs.get("ci") or {"level": stats.DEFAULT_LEVEL, "resamples": stats.DEFAULT_RESAMPLES,
                                     "seed": stats.DEFAULT_SEED}
    what = "t_rel" if metric == "kitti" else "RMSE"
    if aggregate == "sequence":
        notes.append("Aggregation: each statistic per sequence, averaged over the cell's n sequences (as the paper); "
                     + ("Max is the mean of the per-sequence maxima, not the largest error." if metric != "kitti"
                        else "t_rel and r_rel are means of the per-sequence values."))
        notes.append(f"CI: {ci['level']:.0%} percentile bootstrap interval of the mean per-sequence {what}, resampling "
                     f"the cell's sequences ({ci['resamples']:,} resamples, seed {ci['seed']}; vobench.stats); "
                     "with few sequences it is, if anything, narrower than nominal.")
    else:
        notes.append("Aggregation: statistics over all frame pairs pooled across the cell's n sequences; Max is the "
                     "largest error of any pair.")
        notes.append(f"CI: {ci['level']:.0%} block bootstrap interval of the pooled {what}, resampling whole sequences "
                     f"({ci['resamples']:,} resamples, seed {ci['seed']}; vobench.stats).")
    notes.append("NR: no result by the method's own rule (e.g. ORB lost tracking); failed: the run crashed or its "
                 "output was refused (reason in the sequence's status.json); both are excluded and counted apart.")
    notes.append(_static_note(static_dropped))
    if matching:
        notes.append(matching)
    for method, mode in (alignments or {}).items():
        notes.append(f"{method}: {SCALE_NOTES.get(mode, mode)}.")
    if (summary["method"] == "constant-velocity").any():
        notes.append("constant-velocity is an oracle reference: it moves at the ground truth's mean velocity.")
    if by_camera:
        notes.append("Cameras: each camera's MDN mean is scored on its own frames against its own ground truth "
                     "(its ego poses at its own timestamps; only pairs it has, never zero-filled); FUSED is the "
                     "fusion module's pose on the reference camera's (CAM_FRONT's) frames.")
    cols = list(wide.columns)
    first = "method" if not by_camera else "camera"
    if fmt == "md":
        lines = [f"| {first} | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 1)]
        lines += [f"| {idx} | " + " | ".join(str(v) for v in row) + " |" for idx, row in wide.iterrows()]
        return "\n".join(lines) + "\n\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    esc = lambda s: str(s).replace("_", r"\_").replace("±", r"$\pm$").replace("%", r"\%")  # noqa: E731
    lines = [r"\begin{tabular}{l" + "c" * len(cols) + "}", r"\hline",
             esc(first) + " & " + " & ".join(esc(c) for c in cols) + r" \\", r"\hline"]
    lines += [esc(idx) + " & " + " & ".join(esc(v) for v in row) + r" \\" for idx, row in wide.iterrows()]
    lines += [r"\hline", r"\end{tabular}"]
    return "\n".join(lines) + "\n" + "\n".join(f"% {n}" for n in notes) + "\n"


def alignments_of(results_dir) -> dict:
    """method -> alignment used, from the run records (DataError naming a corrupt one)."""
    out = {}
    for run in sorted(Path(results_dir).glob("*/run.json")):
        out[run.parent.name] = read_run_file(run).get("alignment") or "none"
    return out


def static_dropped_of(results_dir) -> dict:
    """method -> names of the static sequences its run dropped (``run.json`` ``static_dropped``),
    or None for a run recorded before the static-scene rule (DataError naming a corrupt record)."""
    out = {}
    for run in sorted(Path(results_dir).glob("*/run.json")):
        dropped = read_run_file(run).get("static_dropped")
        out[run.parent.name] = None if dropped is None else list(dropped)
    return out


def _static_note(static_dropped: dict | None) -> str:
    rule = "static sequences (ground-truth path < 10 m) are dropped before scoring, as the paper"
    if not static_dropped:
        return f"Protocol: {rule}; the dropped count is not stated here."
    recorded = {m: v for m, v in static_dropped.items() if v is not None}
    if not recorded:
        return f"Protocol: {rule}; these results were recorded before the rule (run.json has no count)."
    names = sorted({n for v in recorded.values() for n in v})
    counts = {len(v) for v in recorded.values()}
    text = f"Protocol: {rule}: {len(names)} dropped" + (f" ({', '.join(names)})" if names else "")
    if len(counts) > 1:
        text += "; per method: " + ", ".join(f"{m} {len(v)}" for m, v in sorted(recorded.items()))
    unrecorded = sorted(m for m, v in static_dropped.items() if v is None)
    if unrecorded:
        text += f"; not recorded for {', '.join(unrecorded)}"
    return text + "."


def frame_to_markdown(frame: pd.DataFrame, digits: int = 3) -> str:
    """A plain Markdown table of a DataFrame (floats with ``digits`` decimals)."""
    def cell(v):
        return f"{v:.{digits}f}" if isinstance(v, (float, np.floating)) else str(v)

    cols = list(frame.columns)
    lines = ["| " + " | ".join(map(str, cols)) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"
