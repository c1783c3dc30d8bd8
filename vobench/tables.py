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

Sequences with status ``NR`` or ``failed`` are excluded from the numbers and counted in ``n_nr``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from vobench.data.base import CONDITIONS
from vobench.errors import ConfigError, DataError

__all__ = [
    "METRICS",
    "AGGREGATES",
    "CSV_COLUMNS",
    "load_results",
    "summarise",
    "format_table",
    "SCALE_NOTES",
    "alignments_of",
    "frame_to_markdown",
]

METRICS = ("rpe", "ape", "kitti")
AGGREGATES = ("sequence", "pooled")
CSV_COLUMNS = ["method", "condition", "camera", "n_sequences", "n_nr", "rmse", "max", "mean", "std"]
_STAT_KEYS = ("rmse", "max", "mean", "std")

#: how each alignment handles scale, for the footnote
SCALE_NOTES = {
    "sim3": "monocular, up to scale: Sim(3) Umeyama alignment of the whole estimate to ground truth before scoring",
    "se3": "SE(3) alignment before scoring",
    "none": "metric scale predicted by the method, no alignment",
}
_METHOD_ORDER = ("orb", "deepvo", "ekf", "mcfusion", "zero-motion", "constant-velocity")


def load_results(results_dir, allow_incomplete: bool = False) -> pd.DataFrame:
    """One row per (method, sequence, camera) found under ``results_dir``.

    Columns: method, sequence, condition, camera ('' = the method's own/fused estimate), status,
    alignment, and for each metric the statistics (``rpe_rmse``, ``rpe_max``, ...), the per-pair
    errors (``rpe_errors``, ``ape_errors``) and KITTI ``kitti_t_rel`` / ``kitti_r_rel`` when available.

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
        status = _read_json(status_path, "status")
        if not isinstance(status, dict):
            raise DataError(f"{status_path}: corrupt status file (expected a JSON object); rerun that sequence")
        seen.add((seq_dir.parent.name, seq_dir.name))
        base = {
            "method": str(status.get("method", seq_dir.parent.name)),
            "sequence": str(status.get("sequence", seq_dir.name)),
            "condition": status.get("condition") or "unknown",
            "status": status.get("status", "failed"),
            "alignment": status.get("alignment", "none"),
        }
        if base["status"] not in ("complete", "NR", "failed"):
            raise DataError(f"{status_path}: unknown status {base['status']!r} (expected complete, NR or failed)")
        metrics = {}
        if base["status"] == "complete" and (seq_dir / "metrics.json").is_file():
            metrics = _read_json(seq_dir / "metrics.json", "metrics")
        elif base["status"] == "complete":
            base["status"] = "no ground truth"
        try:
            if not isinstance(metrics, dict):
                raise TypeError("expected a JSON object")
            rows.append({**base, "camera": "", **_flatten(metrics)})
            cameras = metrics.get("cameras", {})
            if not isinstance(cameras, dict):
                raise TypeError("'cameras' is not an object")
            for channel, cam_metrics in cameras.items():
                rows.append({**base, "camera": channel, **_flatten(cam_metrics)})
        except (TypeError, ValueError, AttributeError) as exc:
            raise DataError(f"{seq_dir / 'metrics.json'}: corrupt metrics file ({exc}); rerun that sequence") from None
    for run_path in sorted(root.glob("*/run.json")):
        method_dir = run_path.parent
        run = _read_json(run_path, "run record")
        if not isinstance(run, dict) or not isinstance(run.get("sequences", []), list):
            raise DataError(f"{run_path}: corrupt run record (expected an object with a 'sequences' list)")
        key = run.get("key")
        conditions = run.get("conditions") if isinstance(run.get("conditions"), dict) else {}
        for name in run.get("sequences") or []:
            if (method_dir.name, str(name)) not in seen:
                problems.append((method_dir, str(name), "unfinished or missing (no status.json)",
                                 conditions.get(name, "unknown")))
                continue
            if key is None:
                continue  # results of an older vobench: no key to compare
            st = _read_json(method_dir / str(name) / "status.json", "status")
            if st.get("key") != key:
                diff = [k for k in sorted(set(key) | set(st.get("key") or {})) if (st.get("key") or {}).get(k) != key.get(k)]
                problems.append((method_dir, str(name), f"made with another {'/'.join(diff) or 'key'} than run.json "
                                 f"describes (see run.json 'kept')", st.get("condition") or "unknown"))
    if problems and not allow_incomplete:
        method_dir, name, why, _ = problems[0]
        more = f" (and {len(problems) - 1} more: " + ", ".join(f"{m.name}/{n}" for m, n, _, _ in problems[1:6]) + \
            (", ..." if len(problems) > 6 else "") + ")" if len(problems) > 1 else ""
        raise DataError(f"{method_dir / name}: expected by {method_dir / 'run.json'} but {why}{more}; finish the run "
                        f"(rerun `vobench run` with the same arguments) or pass --allow-incomplete")
    for method_dir, name, why, condition in problems:
        rows = [r for r in rows if not (r["method"] == method_dir.name and r["sequence"] == name)]
        rows.append({"method": method_dir.name, "sequence": name, "condition": condition, "status": "incomplete",
                     "alignment": "none", "camera": "", "incomplete_reason": why})
    columns = ["method", "sequence", "condition", "camera", "status", "alignment"]
    return pd.DataFrame(rows, columns=None if rows else columns)


def _read_json(path: Path, what: str) -> dict:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: corrupt {what} file ({exc.msg} at line {exc.lineno}); rerun that sequence") from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: corrupt {what} file (not UTF-8 text); rerun that sequence") from None


def _flatten(metrics: dict) -> dict:
    if not isinstance(metrics, dict):
        raise TypeError("a metrics block is not an object")
    out = {}
    for key in ("rpe", "ape"):
        block = metrics.get(key)
        if block:
            if not isinstance(block, dict):
                raise TypeError(f"{key!r} is not an object")
            for stat in _STAT_KEYS:
                value = block.get(stat)
                if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
                    raise TypeError(f"{key}.{stat} is not a number")
                out[f"{key}_{stat}"] = value
            errors = block.get("errors", [])
            if not isinstance(errors, list):
                raise TypeError(f"{key}.errors is not a list of numbers")
            out[f"{key}_errors"] = np.asarray(errors, dtype=np.float64).reshape(-1)
    kitti = metrics.get("kitti") or {}
    if not isinstance(kitti, dict):
        raise TypeError("'kitti' is not an object")
    for k in ("t_rel", "r_rel"):
        if k in kitti:
            out[f"kitti_{k}"] = float(kitti[k])
    return out


def _cell(group: pd.DataFrame, metric: str, aggregate: str) -> dict:
    done = group[group["status"] == "complete"]
    key = "kitti_t_rel" if metric == "kitti" else f"{metric}_rmse"
    done = done.dropna(subset=[key]) if key in done.columns else done.iloc[0:0]
    out = {"n_sequences": int(len(done)), "n_nr": int((group["status"] != "complete").sum())}
    if len(done) == 0:
        # complete sequences without a value: the metric is undefined there (KITTI: path < 100 m)
        n_undefined = int((group["status"] == "complete").sum())
        return {**out, **{k: np.nan for k in _STAT_KEYS}, "n_undefined": n_undefined}
    if metric == "kitti":
        # t_rel (%) and r_rel (deg/100 m) averaged over sequences; reported in the rmse/max columns
        return {**out, "rmse": float(done["kitti_t_rel"].mean()), "max": float(done["kitti_r_rel"].mean()),
                "mean": np.nan, "std": np.nan}
    if aggregate == "pooled":
        errors = np.concatenate(list(done[f"{metric}_errors"]))
        return {**out, "rmse": float(np.sqrt(np.mean(errors**2))), "max": float(errors.max()),
                "mean": float(errors.mean()), "std": float(errors.std())}
    return {**out, **{k: float(done[f"{metric}_{k}"].mean()) for k in _STAT_KEYS}}


def summarise(results, metric: str = "rpe", by: str = "condition", split: str = "all",
              aggregate: str = "sequence") -> pd.DataFrame:
    """Long-form table rows with :data:`CSV_COLUMNS`.

    Args:
        results: a results folder or the frame from :func:`load_results`.
        metric: ``rpe`` (translation, m per frame), ``ape`` (translation, m) or ``kitti``.
        by: ``condition`` (rows per method x condition, plus ``all``) or ``camera`` (rows per
            method x camera over the selected split; camera '' is the fused/whole-method row).
        split: ``all`` or one condition (``day``, ``rain``, ``night``) to restrict to.
        aggregate: ``sequence`` (paper) or ``pooled``; see the module docstring.
    """
    if metric not in METRICS:
        raise ConfigError(f"unknown metric {metric!r}; expected one of {', '.join(METRICS)}")
    if aggregate not in AGGREGATES:
        raise ConfigError(f"unknown aggregate {aggregate!r}; expected one of {', '.join(AGGREGATES)}")
    if by not in ("condition", "camera"):
        raise ConfigError(f"unknown grouping {by!r}; expected condition or camera")
    if split not in ("all", *CONDITIONS):
        raise ConfigError(f"unknown split {split!r}; expected all, {', '.join(CONDITIONS)}")
    df = results if isinstance(results, pd.DataFrame) else load_results(results)
    if df.empty:
        raise DataError("no results found")
    if split != "all":
        df = df[df["condition"] == split]
    methods = sorted(df["method"].unique(), key=lambda m: (_METHOD_ORDER.index(m) if m in _METHOD_ORDER else 99, m))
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
                rows.append({"method": method, "condition": cond, "camera": "", **_cell(group, metric, aggregate)})
        else:
            cameras = sorted(c for c in mdf["camera"].unique() if c)
            if not cameras:
                continue
            for cam in [*cameras, ""]:
                group = mdf[mdf["camera"] == cam]
                rows.append({"method": method, "condition": split, "camera": cam, **_cell(group, metric, aggregate)})
    return pd.DataFrame(rows, columns=CSV_COLUMNS + ["n_undefined"]).fillna({"n_undefined": 0})


def _fmt_cell(row, metric: str) -> str:
    if row["n_sequences"] == 0 and row.get("n_undefined", 0):
        return "n/a (path < 100 m)" if metric == "kitti" else "n/a"
    if row["n_sequences"] == 0:
        return f"NR ({row['n_nr']})" if row["n_nr"] else "NR"
    if metric == "kitti":
        text = f"{row['rmse']:.2f} % / {row['max']:.2f} deg/100m"
    else:
        text = f"{row['rmse']:.3f} / {row['max']:.3f} / {row['mean']:.3f}±{row['std']:.3f}"
    if row["n_nr"]:
        text += f" ({row['n_nr']} NR)"
    return text


def format_table(summary: pd.DataFrame, fmt: str = "md", metric: str = "rpe", alignments: dict | None = None,
                 aggregate: str = "sequence") -> str:
    """Render :func:`summarise` rows as Markdown (``md``), LaTeX (``latex``) or long-form ``csv``."""
    if fmt == "csv":
        return summary.to_csv(index=False, columns=CSV_COLUMNS, float_format="%.6g")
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
            "ape": "APE translation (m; methods without Sim(3) are compared after aligning their first pose, evo's --align_origin)",
            "kitti": "KITTI t_rel (%) / r_rel (deg/100 m)"}[metric]
    head = "RMSE / Max / Mean±std" if metric != "kitti" else "t_rel / r_rel"
    notes = [f"{unit}; cells: {head}."]
    notes.append("Aggregation: " + ("each statistic per sequence, averaged over sequences (as the paper)."
                                    if aggregate == "sequence" else "statistics over all frame pairs pooled across sequences."))
    notes.append("NR: no result (method's own rule, or failed); NR sequences are excluded and counted.")
    for method, mode in (alignments or {}).items():
        notes.append(f"{method}: {SCALE_NOTES.get(mode, mode)}.")
    if (summary["method"] == "constant-velocity").any():
        notes.append("constant-velocity is an oracle reference: it moves at the ground truth's mean velocity.")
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
    """method -> alignment used, from the run records."""
    out = {}
    for run in sorted(Path(results_dir).glob("*/run.json")):
        try:
            out[run.parent.name] = json.loads(run.read_text()).get("alignment", "none")
        except json.JSONDecodeError:
            continue
    return out


def frame_to_markdown(frame: pd.DataFrame, digits: int = 3) -> str:
    """A plain Markdown table of a DataFrame (floats with ``digits`` decimals)."""
    def cell(v):
        return f"{v:.{digits}f}" if isinstance(v, (float, np.floating)) else str(v)

    cols = list(frame.columns)
    lines = ["| " + " | ".join(map(str, cols)) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"
