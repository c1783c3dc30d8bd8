"""The robustness table (``vobench table --by fault``): every method's RPE under each camera fault
next to its clean value, per condition, with the ratio to clean and its confidence interval.

Reads a results root as ``vobench run`` writes it: the clean results ``OUT/<method>/`` and each
fault set's ``OUT/faults/<fault name>/<method>/`` (:func:`vobench.runner.results_folder`), each
through :func:`vobench.tables.load_results` (so a fault folder is checked exactly like a clean
one: missing, unfinished or other-key results are refused unless ``allow_incomplete``).

One row per (fault, method, condition, part): over the sequences where the method has a number
both clean and under the fault (``n_sequences``), the mean per-sequence RPE RMSE clean and under
the fault, and their ratio ``mean(fault) / mean(clean)`` with its paired bootstrap interval
(:func:`vobench.stats.paired_ratio`: sequences resampled with both their values). A ratio of 1
is no degradation. Sequences the method finished clean but not under the fault are ``n_lost``
(NR: e.g. the single-camera methods when their camera is missing; failed: crashed): they are in
no mean, and a method that lost every sequence has no ratio (``NR`` in the table).

RPE only scores the poses a method returns, so a ratio alone can flatter a method that stops
estimating where the fault starts (ORB losing track when its camera goes dark is scored on the
frames before). ``coverage_clean`` / ``coverage_faulted`` say how much was scored: over the same
n sequences, the estimate poses matched to ground-truth frames / the ground-truth frames
(``frames_matched`` / ``frames_expected`` of :func:`vobench.tables.load_results`), clean and
under the fault.

A method with results under a fault but no clean run (no ``OUT/<method>/``) is not dropped: its
rows are there with ``n_sequences`` 0 and no clean value, faulted value or ratio (``n/a (no clean
result)`` in the table), and the table's notes list it as having no clean run, so a missing
baseline run is seen rather than read as "this method was not tested" (``attrs["no_clean"]``:
method -> the faults it has results under).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from vobench import stats
from vobench.data.base import CONDITIONS
from vobench.errors import DataError
from vobench.method_api import Status
from vobench.records import read_run_file
from vobench.style import ordered

__all__ = ["COLUMNS", "fault_names", "load_fault_results", "summarise_faults", "format_fault_table",
           "format_fault_overview", "least_degraded"]

COLUMNS = ["fault", "spec", "method", "condition", "part", "n_sequences", "n_lost", "clean", "faulted", "ratio",
           "ratio_low", "ratio_high", "coverage_clean", "coverage_faulted"]
_PREFIX = {"trans": "rpe", "rot": "rpe_rot"}
_UNIT = {"trans": "m per frame", "rot": "deg per frame"}


def fault_names(results_dir) -> list:
    """``(name, spec)`` of every fault folder under ``results_dir/faults/`` that holds a run, in
    the order of the standard suite first, then by name.

    Raises:
        DataError: a corrupt run record, or a fault folder whose methods ran under different fault
            sets (spec or seed; naming each method's).
    """
    from vobench.faults import STANDARD_SUITE
    from vobench.runner import FAULTS_DIR

    out, sets = {}, {}
    for run_path in sorted(Path(results_dir).glob(f"{FAULTS_DIR}/*/*/run.json")):
        fault = read_run_file(run_path).get("fault") or {}
        name = run_path.parent.parent.name
        out.setdefault(name, fault.get("spec", ""))
        sets.setdefault(name, {}).setdefault(fault.get("key"), []).append(
            f"{run_path.parent.name}: {fault.get('spec', 'no fault recorded')} (seed {fault.get('seed')})")
    for name, found in sets.items():
        if len(found) > 1:  # one name, one fault set: never two specs read as one
            raise DataError(f"{Path(results_dir) / FAULTS_DIR / name}: holds the results of {len(found)} different "
                            f"fault sets under one name ({'; '.join(m for ms in found.values() for m in ms)}); rerun "
                            "them so that each --fault-name holds one fault set")
    order = list(STANDARD_SUITE)
    return sorted(out.items(), key=lambda kv: (order.index(kv[0]) if kv[0] in order else len(order), kv[0]))


def load_fault_results(results_dir, allow_incomplete: bool = False) -> pd.DataFrame:
    """:func:`vobench.tables.load_results` rows of the clean results (``fault`` = ``""``) and of
    every fault folder (``fault`` = its name, ``spec`` = its canonical spec), whole-method rows only.

    Raises:
        DataError: no fault folder, a folder the tables refuse (see :func:`load_results`), or
            clean and faulted results of different datasets.
    """
    from vobench import tables
    from vobench.runner import FAULTS_DIR

    root = Path(results_dir)
    faults = fault_names(root)
    if not faults:
        raise DataError(f"{root}: no fault results (no {FAULTS_DIR}/<name>/<method>/run.json); run "
                        "`vobench run --fault SPEC` or `vobench benchmark --faults` first")
    frames = [tables.load_results(root, allow_incomplete).assign(fault="", spec="")]
    for name, spec in faults:
        frames.append(tables.load_results(root / FAULTS_DIR / name, allow_incomplete).assign(fault=name, spec=spec))
    df = pd.concat(frames, ignore_index=True)
    tables.check_one_dataset(df, root)  # clean and faulted results of one dataset, or no ratio at all
    return df[df["camera"] == ""].reset_index(drop=True)


def summarise_faults(results, parts=("trans", "rot"), level: float = stats.DEFAULT_LEVEL,
                     resamples: int = stats.DEFAULT_RESAMPLES, seed: int = stats.DEFAULT_SEED) -> pd.DataFrame:
    """Rows with :data:`COLUMNS` (see the module docstring) from a results root or the frame of
    :func:`load_fault_results`; conditions in the order day, rain, night, all (those present).
    Methods without a clean run have rows too (no clean value, no ratio), listed in
    ``attrs["no_clean"]`` (method -> fault names)."""
    df = results if isinstance(results, pd.DataFrame) else load_fault_results(results)
    clean = df[df["fault"] == ""]
    rows, no_clean = [], {}
    for name in [f for f in df["fault"].drop_duplicates() if f]:
        fdf = df[df["fault"] == name]
        spec = str(fdf["spec"].iloc[0])
        for method in ordered(fdf["method"].unique()):
            c_m, f_m = clean[clean["method"] == method], fdf[fdf["method"] == method]
            if c_m.empty:  # kept, with no clean value and no ratio: its rows say so (module docstring)
                no_clean.setdefault(method, []).append(name)
            present = [c for c in CONDITIONS if (f_m["condition"] == c).any()]
            for cond in [*present, "all"]:
                cc = c_m if cond == "all" else c_m[c_m["condition"] == cond]
                ff = f_m if cond == "all" else f_m[f_m["condition"] == cond]
                for part in parts:
                    rows.append({"fault": name, "spec": spec, "method": method, "condition": cond, "part": part,
                                 **_cell(cc, ff, _PREFIX[part], level, resamples, seed)})
    frame = pd.DataFrame(rows, columns=COLUMNS)
    frame.attrs["ci"] = {"level": float(level), "resamples": int(resamples), "seed": int(seed)}
    frame.attrs["no_clean"] = no_clean
    return frame


def _values(group: pd.DataFrame, prefix: str) -> dict:
    col = f"{prefix}_rmse"
    done = group[group["status"] == Status.COMPLETE]
    if col not in done.columns:
        return {}
    return {s: v for s, v in zip(done["sequence"], done[col]) if v is not None and np.isfinite(v)}


def _coverage(group: pd.DataFrame, names) -> float:
    """Matched / ground-truth frames summed over the sequences ``names`` of ``group`` (NaN when
    not recorded)."""
    if not names or not {"frames_matched", "frames_expected"} <= set(group.columns):
        return np.nan
    g = group[group["sequence"].isin(names)]
    matched = pd.to_numeric(g["frames_matched"], errors="coerce").to_numpy(np.float64)
    expected = pd.to_numeric(g["frames_expected"], errors="coerce").to_numpy(np.float64)
    if len(g) != len(names) or not (np.isfinite(matched).all() and np.isfinite(expected).all()) or expected.sum() <= 0:
        return np.nan
    return float(matched.sum() / expected.sum())


def _cell(clean: pd.DataFrame, faulted: pd.DataFrame, prefix: str, level, resamples, seed) -> dict:
    c, f = _values(clean, prefix), _values(faulted, prefix)
    iv, names = stats.paired_ratio(f, c, level=level, resamples=resamples, seed=seed)
    lost = sum(1 for s in c if s in set(faulted["sequence"]) and s not in f)
    done_c, done_f = clean[clean["status"] == Status.COMPLETE], faulted[faulted["status"] == Status.COMPLETE]
    return {"n_sequences": len(names), "n_lost": int(lost),
            "clean": float(np.mean([c[s] for s in names])) if names else np.nan,
            "faulted": float(np.mean([f[s] for s in names])) if names else np.nan,
            "ratio": iv.estimate, "ratio_low": iv.low, "ratio_high": iv.high,
            "coverage_clean": _coverage(done_c, names), "coverage_faulted": _coverage(done_f, names)}


def least_degraded(summary: pd.DataFrame, part: str = "trans", references: bool = False) -> list:
    """Per fault, the least degraded method over all conditions: the fewest sequences lost to the
    fault first, then the smallest ratio (a method that gives up on most sequences is not the most
    robust because the few it kept degraded little). Returns ``(fault, method, row, overlapping)``
    where ``overlapping`` lists the methods that lost as few sequences and whose interval overlaps
    its interval (no clear winner when not empty). Reference methods are left out unless
    ``references``."""
    from vobench.style import REFERENCE_METHODS

    out = []
    s = summary[(summary["part"] == part) & (summary["condition"] == "all") & summary["ratio"].notna()]
    if not references:
        s = s[~s["method"].isin(REFERENCE_METHODS)]
    for name in s["fault"].drop_duplicates():
        g = s[s["fault"] == name].sort_values(["n_lost", "ratio"], kind="stable")
        best = g.iloc[0]
        overlap = [r.method for r in g.iloc[1:].itertuples()
                   if r.n_lost == best.n_lost and np.isfinite(best.ratio_high) and np.isfinite(r.ratio_low)
                   and r.ratio_low <= best.ratio_high]
        out.append((name, best.method, best, overlap))
    return out


def _fmt(v: float, d: int) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{d}f}"


def _coverage_cell(row) -> str:
    """``100 -> 50 %``: the frames scored clean and under the fault (percent of ground truth)."""
    c, f = row.coverage_clean, row.coverage_faulted
    if not (np.isfinite(c) and np.isfinite(f)):
        return "–"
    return f"{100 * c:.0f} -> {100 * f:.0f} %"


def _overview_cell(row) -> str:
    if not np.isfinite(row.ratio):
        return f"NR ({row.n_lost} lost)" if row.n_lost else "n/a"
    cell = f"{row.ratio:.2f} [{_fmt(row.ratio_low, 2)}, {_fmt(row.ratio_high, 2)}]"
    if row.n_lost:
        cell += f", {row.n_lost} lost"
    c, f = row.coverage_clean, row.coverage_faulted
    if np.isfinite(c) and np.isfinite(f) and round(100 * c) != round(100 * f):
        cell += f", frames {_coverage_cell(row)}"
    return cell


def format_fault_overview(summary: pd.DataFrame, part: str = "trans", condition: str = "all") -> str:
    """One Markdown row per fault, one column per method: the ratio under fault / clean with its
    interval over ``condition``'s sequences, with the sequences lost and the frames scored where
    the fault changed them (the cells of :func:`format_fault_table`, side by side)."""
    s = summary[(summary["part"] == part) & (summary["condition"] == condition)]
    if s.empty:
        raise DataError(f"no fault results to tabulate for condition {condition!r}")
    methods = ordered(s["method"].unique())
    lines = ["| fault | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    for name in s["fault"].drop_duplicates():
        g = s[s["fault"] == name].set_index("method")
        cells = [_overview_cell(next(g.loc[[m]].itertuples())) if m in g.index else "–" for m in methods]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    n = int(s.groupby("method")["n_sequences"].max().max()) if len(s) else 0
    what = "translation" if part == "trans" else "rotation"
    note = (f"RPE {what}, {condition} conditions: mean under the fault / mean clean over the sequences with both "
            f"(up to n = {n}), 95 % paired bootstrap interval; K lost: sequences finished clean but not under the "
            "fault (in no mean); frames: ground-truth frames scored, clean -> under the fault, where they differ.")
    return "\n".join(lines) + "\n\n- " + note + "\n"


def format_fault_table(summary: pd.DataFrame, fmt: str = "md", part: str = "trans") -> str:
    """Markdown (``md``) of one part of :func:`summarise_faults`, or every row as ``csv``."""
    if fmt == "csv":
        return summary.to_csv(index=False, columns=COLUMNS, float_format="%.6g")
    from vobench.tables import decimals_for

    s = summary[summary["part"] == part]
    if s.empty:
        raise DataError("no fault results to tabulate")
    vals = s[["clean", "faulted"]].to_numpy(np.float64).ravel()
    vals = vals[np.isfinite(vals) & (vals > 0)]
    d = decimals_for(float(vals.min())) if len(vals) else 3
    lines = ["| fault | method | condition | n | clean | under fault | ratio [95 % CI] | lost | frames scored |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in s.itertuples():
        if np.isfinite(r.ratio):
            ratio = f"{r.ratio:.2f} [{_fmt(r.ratio_low, 2)}, {_fmt(r.ratio_high, 2)}]"
        else:
            ratio = "NR" if r.n_lost else "n/a (no clean result)"
        lines.append(f"| {r.fault} | {r.method} | {r.condition} | {r.n_sequences} | {_fmt(r.clean, d)} | "
                     f"{_fmt(r.faulted, d)} | {ratio} | {r.n_lost} | {_coverage_cell(r)} |")
    ci = summary.attrs.get("ci") or {"level": stats.DEFAULT_LEVEL, "resamples": stats.DEFAULT_RESAMPLES,
                                     "seed": stats.DEFAULT_SEED}
    what = "translation" if part == "trans" else "rotation"
    notes = [f"RPE {what} ({_UNIT[part]}, delta 1 frame): the mean over the n sequences of each sequence's RMSE, "
             "clean and under the fault, on the sequences where the method has both.",
             f"Ratio: mean under the fault / mean clean (1 = no degradation); CI: {ci['level']:.0%} paired percentile "
             f"bootstrap of that ratio, resampling sequences with both their values ({ci['resamples']:,} resamples, "
             f"seed {ci['seed']}; vobench.stats.paired_ratio).",
             "lost: sequences the method finished clean but not under the fault (NR by its own rule, e.g. its camera "
             "is missing, or failed); they are in no mean. NR in the ratio column: every sequence lost; n/a: the "
             "method has no clean result to compare with. A condition with one sequence has no interval (–).",
             "frames scored: over the same n sequences, the ground-truth frames matched by an estimate pose, clean -> "
             "under the fault (RPE scores only the poses a method returns: a method that stops estimating when the "
             "fault starts is scored on the frames before it).",
             "Faults (results under faults/<name>/): " + "; ".join(
                 f"{n} = `{sp}`"
                 for n, sp in summary[["fault", "spec"]].drop_duplicates().itertuples(index=False)) + "."]
    no_clean = summary.attrs.get("no_clean") or {}
    if no_clean:
        notes.append("No clean run (no ratio): " + "; ".join(f"{m} ({', '.join(f)})" for m, f in no_clean.items())
                     + ": results under faults/<name>/ only; run them clean into the same results root to compare.")
    best = least_degraded(summary, part)
    if best:
        notes.append("Least degraded over all conditions (fewest sequences lost, then the smallest ratio; reference "
                     "methods left out): " + "; ".join(
            f"{name}: {m} ({r.ratio:.2f} [{_fmt(r.ratio_low, 2)}, {_fmt(r.ratio_high, 2)}]"
            + (f", {r.n_lost} lost" if r.n_lost else "")
            + (f"; interval overlaps {', '.join(o)}" if o else "") + ")" for name, m, r, o in best) + ".")
    return "\n".join(lines) + "\n\n" + "\n".join(f"- {n}" for n in notes) + "\n"
