"""Paired comparisons of methods and condition effects from stored results.

:func:`compare` pairs two methods over the sequences both ran, per condition (and ``all``), on the
per-sequence headline number of a table cell (RMSE of the chosen metric and part; KITTI: t_rel),
with :func:`vobench.stats.paired_comparison`. A sequence one side lacks (NR, failed, incomplete,
or not run at all) is listed with its reason and used on neither side. :func:`condition_effects`
gives, per method, every pair of conditions (rain - day, night - day, night - rain), paired over
a pairing key when the data have one (see :func:`pairing_keys`).
:func:`format_comparisons` / :func:`format_effects` render them as Markdown, LaTeX or CSV.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from vobench import stats, tables
from vobench.data.base import CONDITIONS
from vobench.errors import ConfigError, DataError
from vobench.records import read_status_file

__all__ = ["MethodComparison", "compare", "compare_all", "condition_effects", "pairing_keys",
           "format_comparisons", "format_effects", "PAIRING_FLAGS"]

#: sequence flags (status.json ``flags``) read as the pairing key of a route rendered under several conditions
PAIRING_FLAGS = ("route", "route_id", "pair")


@dataclass(frozen=True)
class MethodComparison:
    """``a`` against ``b`` in one condition: the paired result and why sequences were left out.

    Attributes:
        condition: ``day`` / ``rain`` / ``night`` / ``all``.
        result: the :class:`vobench.stats.PairedComparison`.
        missing: sequence -> reason it is unpaired, e.g. ``"orb: NR"``, ``"ekf: not run"``.
        metric, part: what was compared (per-sequence RMSE of it).
    """

    condition: str
    result: stats.PairedComparison
    missing: dict = field(default_factory=dict)
    metric: str = "rpe"
    part: str = "trans"


def _values(rows: pd.DataFrame, method: str, metric: str, part: str) -> tuple:
    """(sequence -> value or None, sequence -> status, sequence -> condition) of a method's whole-estimate rows."""
    prefix = tables.metric_prefix(metric, part)
    key = "kitti_t_rel" if metric == "kitti" else f"{prefix}_rmse"
    mine = rows[(rows["method"] == method) & (rows["camera"] == "")]
    values, status, condition = {}, {}, {}
    for r in mine.itertuples(index=False):
        r = r._asdict()
        v = r.get(key)
        ok = r["status"] == "complete" and v is not None and np.isfinite(float(v))
        values[r["sequence"]] = float(v) if ok else None
        status[r["sequence"]] = r["status"] if r["status"] != "complete" or ok else "no value"
        condition[r["sequence"]] = r["condition"]
    return values, status, condition


def compare(results, a: str, b: str, metric: str = "rpe", part: str = "trans", split: str = "all",
            level: float = stats.DEFAULT_LEVEL, resamples: int = stats.DEFAULT_RESAMPLES,
            seed: int = stats.DEFAULT_SEED) -> list:
    """:class:`MethodComparison` of ``a`` vs ``b`` per condition (``day``, ``rain``, ``night``, ``all``;
    only ``split`` when one condition is given).

    Args:
        results: a results folder or the frame from :func:`vobench.tables.load_results`.

    Raises:
        ConfigError: ``a == b``, an unknown method, metric, part or split.
    """
    rows = results if isinstance(results, pd.DataFrame) else tables.load_results(results)
    if rows.empty:
        raise DataError("no results found")
    known = sorted(rows["method"].unique())
    for m in (a, b):
        if m not in known:
            raise ConfigError(f"no results for method {m!r}; methods here: {', '.join(known)}")
    if a == b:
        raise ConfigError(f"compare needs two different methods, got {a} twice")
    if split not in ("all", *CONDITIONS):
        raise ConfigError(f"unknown split {split!r}; expected all, {', '.join(CONDITIONS)}")
    va, sa, ca = _values(rows, a, metric, part)
    vb, sb, cb = _values(rows, b, metric, part)
    conditions = {**cb, **ca}
    out = []
    for cond in ([*CONDITIONS, "all"] if split == "all" else [split]):
        names = [n for n in sorted(conditions) if cond == "all" or conditions[n] == cond]
        if not names:
            continue
        pa = {n: va.get(n) for n in names}
        pb = {n: vb.get(n) for n in names}
        res = stats.paired_comparison(pa, pb, a, b, level=level, resamples=resamples, seed=seed)
        missing = {}
        for n in names:
            if pa[n] is None or pb[n] is None:
                why = [f"{m}: {s.get(n, 'not run')}" for m, v, s in ((a, pa[n], sa), (b, pb[n], sb)) if v is None]
                missing[n] = ", ".join(why)
        out.append(MethodComparison(cond, res, missing, metric, part))
    return out


def compare_all(results, methods=None, **kwargs) -> list:
    """:func:`compare` for every pair of methods (in table order), flattened."""
    rows = results if isinstance(results, pd.DataFrame) else tables.load_results(results)
    if rows.empty:
        raise DataError("no results found")
    order = tables._METHOD_ORDER  # noqa: SLF001 - the tables' method order
    found = sorted(rows["method"].unique(), key=lambda m: (order.index(m) if m in order else 99, m))
    methods = list(methods) if methods else found
    out = []
    for a, b in itertools.combinations(methods, 2):
        out += compare(rows, a, b, **kwargs)
    return out


def pairing_keys(results_dir, method: str) -> dict:
    """sequence -> pairing key (a route rendered under several conditions) from the sequence's
    ``flags`` in ``status.json`` (:data:`PAIRING_FLAGS`), or None where it has none."""
    out = {}
    for status_path in sorted(Path(results_dir, method).glob("*/status.json")):
        status = read_status_file(status_path)
        flags = status.get("flags")
        key = None
        if isinstance(flags, dict):
            key = next((flags[f] for f in PAIRING_FLAGS if flags.get(f) not in (None, "", False)), None)
        out[str(status.get("sequence", status_path.parent.name))] = None if key is None else str(key)
    return out


def condition_effects(results, method: str, metric: str = "rpe", part: str = "trans", keys: dict | None = None,
                      level: float = stats.DEFAULT_LEVEL, resamples: int = stats.DEFAULT_RESAMPLES,
                      seed: int = stats.DEFAULT_SEED) -> list:
    """:class:`vobench.stats.ConditionEffect` of ``method`` for every pair of conditions
    (``rain - day``, ``night - day``, ``night - rain``) present in its results.

    Args:
        keys: sequence -> pairing key (None: read with :func:`pairing_keys` when ``results`` is a
            folder; a frame without keys gives unpaired effects).
    """
    rows = results if isinstance(results, pd.DataFrame) else tables.load_results(results)
    if keys is None and not isinstance(results, pd.DataFrame):
        keys = pairing_keys(results, method)
    keys = keys or {}
    values, _, condition = _values(rows, method, metric, part)
    out = []
    for ca, cb in itertools.combinations(CONDITIONS, 2):
        na = [n for n, c in condition.items() if c == ca and values[n] is not None]
        nb = [n for n, c in condition.items() if c == cb and values[n] is not None]
        if not na or not nb:
            continue
        out.append(stats.condition_effect([values[n] for n in na], [values[n] for n in nb], method, ca, cb,
                                          keys_a=[keys.get(n) for n in na], keys_b=[keys.get(n) for n in nb],
                                          level=level, resamples=resamples, seed=seed))
    return out


def _unit(metric: str, part: str) -> str:
    if metric == "kitti":
        return "KITTI t_rel (%)"
    if part == "rot":
        return "RPE rotation RMSE (deg per frame, evo angle_deg)"
    return {"rpe": "RPE translation RMSE (m per frame)", "ape": "APE translation RMSE (m)"}[metric]


def _fmt_p(p: float) -> str:
    return "n/a" if not np.isfinite(p) else (f"{p:.3f}" if p >= 0.001 else f"{p:.1e}")


def _render(frame: pd.DataFrame, fmt: str, notes: list) -> str:
    if fmt == "csv":
        return frame.to_csv(index=False, float_format="%.6g")
    if fmt == "md":
        return tables.frame_to_markdown(frame) + "\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    if fmt == "latex":
        esc = lambda s: str(s).replace("_", r"\_").replace("%", r"\%").replace("−", "-")  # noqa: E731
        cols = list(frame.columns)
        lines = [r"\begin{tabular}{" + "l" * len(cols) + "}", r"\hline", " & ".join(esc(c) for c in cols) + r" \\",
                 r"\hline"]
        lines += [" & ".join(esc(f"{v:.3f}" if isinstance(v, (float, np.floating)) else v) for v in row) + r" \\"
                  for row in frame.itertuples(index=False)]
        lines += [r"\hline", r"\end{tabular}"]
        return "\n".join(lines) + "\n" + "\n".join(f"% {n}" for n in notes) + "\n"
    raise ConfigError(f"unknown format {fmt!r}; expected md, latex or csv")


def format_comparisons(comparisons: list, fmt: str = "md") -> str:
    """One row per (pair, condition): means, the paired difference with its interval, wins / ties /
    losses, the Wilcoxon p and the verdict; the unpaired sequences are listed under the table
    (``csv``: in an ``unpaired`` column)."""
    if not comparisons:
        raise DataError("nothing to compare")
    first = comparisons[0]
    rows = []
    for c in comparisons:
        r = c.result
        d = r.difference
        row = {"A": r.a, "B": r.b, "condition": c.condition, "n": r.n, "mean A": r.mean_a, "mean B": r.mean_b,
               "A - B": d.estimate}
        if fmt == "csv":
            row.update({"ci_low": d.low, "ci_high": d.high, "wins": r.wins, "ties": r.ties, "losses": r.losses,
                        "p_wilcoxon": r.p_wilcoxon, "verdict": r.verdict,
                        "unpaired": "; ".join(f"{n} ({why})" for n, why in c.missing.items())})
        else:
            row.update({"95 % CI": "[n/a]" if not d.defined else f"[{d.low:+.3f}, {d.high:+.3f}]",
                        "W/T/L": f"{r.wins}/{r.ties}/{r.losses}", "Wilcoxon p": _fmt_p(r.p_wilcoxon),
                        "verdict": r.verdict})
        rows.append(row)
    frame = pd.DataFrame(rows)
    d0 = first.result.difference
    notes = [f"{_unit(first.metric, first.part)} per sequence; A - B is the mean over the n sequences both have a "
             "number for (negative: A has the lower error); W/T/L: sequences where A is lower / equal / higher.",
             f"CI: {d0.level:.0%} percentile bootstrap interval of the mean paired difference, resampling sequences "
             f"({d0.resamples:,} resamples, seed {d0.seed}); verdict 'A ahead' / 'B ahead' only when the interval "
             "excludes 0, else 'tied'. Wilcoxon: two-sided signed-rank test (scipy.stats.wilcoxon, zero differences "
             "dropped), reported, not used for the verdict."]
    # each unpaired sequence once: from the "all" rows when there are any (they hold every condition's)
    listed = [c for c in comparisons if c.condition == "all"] or comparisons
    unpaired = [(c, n, why) for c in listed for n, why in c.missing.items()]
    if unpaired:
        notes.append("Unpaired (left out of both sides): " + "; ".join(
            f"{c.result.a} vs {c.result.b} {n} ({why})" for c, n, why in unpaired) + ".")
    else:
        notes.append("Every sequence of each condition is paired (no NR, failed or missing on either side).")
    return _render(frame, fmt, notes)


def format_effects(effects: list, fmt: str = "md", metric: str = "rpe", part: str = "trans") -> str:
    """One row per (method, condition pair): the difference with its interval, the test and verdict."""
    if not effects:
        raise DataError("no condition effects (each method needs results in two conditions)")
    rows = []
    for e in effects:
        d = e.difference
        row = {"method": e.method, "effect": f"{e.b} - {e.a}", "n": f"{e.n_a}+{e.n_b}" if not e.paired else
               f"{e.n_a} pairs", "difference": d.estimate}
        if fmt == "csv":
            row.update({"ci_low": d.low, "ci_high": d.high, "paired": e.paired, "test": e.test, "p": e.p_value,
                        "verdict": e.verdict})
        else:
            row.update({"95 % CI": "[n/a]" if not d.defined else f"[{d.low:+.3f}, {d.high:+.3f}]",
                        "paired": "yes" if e.paired else "no", "test": e.test, "p": _fmt_p(e.p_value),
                        "verdict": e.verdict})
        rows.append(row)
    d0 = effects[0].difference
    notes = [f"{_unit(metric, part)} per sequence; difference = mean in the second condition minus the first.",
             f"Paired over routes where the data render a route under both conditions (pairing key in the "
             f"sequence flags: {', '.join(PAIRING_FLAGS)}): bootstrap of the mean per-route difference and the "
             "Wilcoxon signed-rank test; otherwise unpaired: each condition's sequences resampled on their own and "
             "the Mann-Whitney U test (both two-sided, scipy).",
             f"CI: {d0.level:.0%} percentile bootstrap ({d0.resamples:,} resamples, seed {d0.seed}); the verdict "
             "names a difference only when the interval excludes 0."]
    return _render(pd.DataFrame(rows), fmt, notes)
