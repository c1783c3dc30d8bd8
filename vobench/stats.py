"""Statistics over sequences: bootstrap confidence intervals, paired method comparisons and
condition effects, each as a typed result.

The unit of replication is the **sequence**: the frame pairs of one sequence are correlated (one
route, one lighting, one failure mode), so every interval here resamples whole sequences, never
frame pairs. All intervals are percentile bootstrap intervals from :func:`scipy.stats.bootstrap`
(``DEFAULT_RESAMPLES`` = 10,000 resamples, ``DEFAULT_LEVEL`` = 95 %), seeded (``DEFAULT_SEED``;
the seed is part of every result), so a table is reproducible to the last digit.

* :func:`bootstrap_mean`: the interval of a mean over sequences (the paper's "sequence"
  aggregation: each statistic per sequence, then averaged).
* :func:`block_bootstrap_pooled`: the pooled aggregation (statistics over all frame pairs of a
  cell) resampled by blocks = whole sequences.
* :func:`paired_comparison`: two methods on the same sequences: the mean paired difference
  ``A - B`` with its interval, wins / ties / losses and the Wilcoxon signed-rank p-value
  (:func:`scipy.stats.wilcoxon`); the verdict is decided by the interval alone: ``A ahead`` when
  it lies below 0 (lower error), ``B ahead`` when above, ``tied`` when it contains 0. Sequences
  only one side has a number for are listed (``only_a`` / ``only_b``), never used on one side.
* :func:`paired_ratio`: one method under two inputs on the same sequences (a fault against the
  clean run): the ratio of the means ``mean(a) / mean(b)`` over the sequences both have a number
  for, with a paired percentile bootstrap interval (sequences resampled with both their values).
* :func:`condition_effect`: one method, condition ``B`` minus condition ``A``. When the data
  pair sequences across conditions (a pairing key such as a route id rendered under every
  condition) the difference is paired over the keys both conditions hold (bootstrap over keys,
  Wilcoxon signed-rank); otherwise the two groups are resampled independently and the stated
  test is the Mann-Whitney U test (:func:`scipy.stats.mannwhitneyu`).

A percentile bootstrap interval of a mean over ``n`` sequences is narrower than nominal for small
``n`` (it uses the plug-in variance and normal-like tails). Measured on 400 seeded normal samples
at nominal 95 % (2,000 resamples): coverage 0.86 for ``n = 6``, 0.92 for ``n = 18``, 0.95 for
``n = 40`` (``tests/test_stats.py`` checks the nominal rate at ``n = 40``). With 6 sequences per
cell the intervals are therefore, if anything, optimistic.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats as sps

from vobench.errors import ConfigError

__all__ = [
    "DEFAULT_LEVEL",
    "DEFAULT_RESAMPLES",
    "DEFAULT_SEED",
    "Interval",
    "PooledInterval",
    "PairedComparison",
    "ConditionEffect",
    "bootstrap_mean",
    "block_bootstrap_pooled",
    "paired_comparison",
    "paired_ratio",
    "condition_effect",
]

DEFAULT_LEVEL = 0.95
DEFAULT_RESAMPLES = 10_000
DEFAULT_SEED = 0

#: a paired difference smaller than this (in the metric's unit) is a tie
TIE_TOLERANCE = 1e-12


@dataclass(frozen=True)
class Interval:
    """A statistic over sequences with its bootstrap confidence interval.

    Attributes:
        estimate: the statistic on the data (e.g. the mean over sequences).
        low, high: the interval (NaN when it is undefined: fewer than 2 sequences).
        n: number of sequences (bootstrap units).
        level, resamples, seed: of the bootstrap.
        method: what was resampled, in words (for footnotes).
    """

    estimate: float
    low: float
    high: float
    n: int
    level: float = DEFAULT_LEVEL
    resamples: int = DEFAULT_RESAMPLES
    seed: int = DEFAULT_SEED
    method: str = "percentile bootstrap of the mean over sequences"

    @property
    def defined(self) -> bool:
        return bool(np.isfinite(self.low) and np.isfinite(self.high))

    def excludes(self, value: float = 0.0) -> bool:
        """True when the interval lies entirely above or below ``value``."""
        return self.defined and (self.low > value or self.high < value)

    def text(self, digits: int = 3) -> str:
        """``0.109 [0.091, 0.128]`` (``0.109 [n/a]`` when undefined)."""
        est = f"{self.estimate:.{digits}f}"
        if not self.defined:
            return f"{est} [n/a]"
        return f"{est} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


@dataclass(frozen=True)
class PooledInterval:
    """Pooled statistics over all frame pairs of a cell, each with its block-bootstrap interval
    (blocks = whole sequences)."""

    rmse: Interval
    max: Interval
    mean: Interval
    std: Interval


@dataclass(frozen=True)
class PairedComparison:
    """Method ``a`` against method ``b`` over the sequences both have a number for.

    Attributes:
        a, b: method names.
        difference: mean over the paired sequences of ``a - b`` with its interval (negative:
            ``a`` has the lower error).
        wins, ties, losses: sequences where ``a``'s error is lower / equal / higher than ``b``'s.
        p_wilcoxon: two-sided Wilcoxon signed-rank p-value (:func:`scipy.stats.wilcoxon`, zero
            differences dropped); NaN when every difference is zero or fewer than 1 pair.
        verdict: ``"<a> ahead"``, ``"tied"`` or ``"<b> ahead"``, from the interval only.
        sequences: the paired sequence names, in order.
        only_a, only_b: sequences only one side has a number for (NR, failed, missing on the
            other), excluded from both sides.
        mean_a, mean_b: each method's mean over the paired sequences.
    """

    a: str
    b: str
    difference: Interval
    wins: int
    ties: int
    losses: int
    p_wilcoxon: float
    verdict: str
    sequences: tuple
    only_a: tuple = ()
    only_b: tuple = ()
    mean_a: float = float("nan")
    mean_b: float = float("nan")

    @property
    def n(self) -> int:
        return len(self.sequences)


@dataclass(frozen=True)
class ConditionEffect:
    """One method's statistic in condition ``b`` minus condition ``a``.

    Attributes:
        difference: mean(b) - mean(a) with its interval (paired: mean over keys of b - a).
        paired: True when paired over the pairing key (e.g. a route rendered in both conditions).
        test, p_value: the stated test (``wilcoxon signed-rank`` when paired, ``mann-whitney u``
            otherwise) and its two-sided p-value.
        n_a, n_b: sequences (or, paired, keys) used on each side.
        keys: the pairing keys used (paired only).
        verdict: ``"higher in <b>"``, ``"lower in <b>"`` or ``"no difference shown"``, from the
            interval only.
    """

    method: str
    a: str
    b: str
    difference: Interval
    paired: bool
    test: str
    p_value: float
    n_a: int
    n_b: int
    verdict: str
    keys: tuple = field(default=())


def _check(level: float, resamples: int) -> None:
    if not 0.0 < level < 1.0:
        raise ConfigError(f"confidence level must be in (0, 1), got {level}")
    if int(resamples) < 100:
        raise ConfigError(f"bootstrap needs at least 100 resamples, got {resamples}")


def _values(values, what: str = "values") -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64).ravel()
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{what}: non-finite value(s); drop NR / failed sequences before the statistics")
    return arr


def _bootstrap(data: tuple, statistic, *, paired: bool, level: float, resamples: int, seed: int):
    """Percentile bootstrap (low, high) of ``statistic`` via :func:`scipy.stats.bootstrap`;
    (nan, nan) when some sample has fewer than 2 values, or every resample gives the same value."""
    if min(len(d) for d in data) < 2:
        return float("nan"), float("nan")
    if all(np.ptp(d) == 0 for d in data):  # degenerate: every resample equals the estimate
        value = float(statistic(*data, axis=-1))
        return value, value
    res = sps.bootstrap(data, statistic, n_resamples=int(resamples), confidence_level=level, method="percentile",
                        paired=paired, vectorized=True, random_state=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def bootstrap_mean(values, level: float = DEFAULT_LEVEL, resamples: int = DEFAULT_RESAMPLES,
                   seed: int = DEFAULT_SEED) -> Interval:
    """The mean of per-sequence ``values`` with its percentile bootstrap interval over sequences."""
    _check(level, resamples)
    x = _values(values)
    if len(x) == 0:
        return Interval(float("nan"), float("nan"), float("nan"), 0, level, resamples, seed)
    low, high = _bootstrap((x,), lambda v, axis: np.mean(v, axis=axis), paired=False, level=level,
                           resamples=resamples, seed=seed)
    return Interval(float(np.mean(x)), low, high, len(x), level, int(resamples), int(seed))


def block_bootstrap_pooled(errors_per_sequence, level: float = DEFAULT_LEVEL, resamples: int = DEFAULT_RESAMPLES,
                           seed: int = DEFAULT_SEED) -> PooledInterval:
    """Pooled RMSE / Max / Mean / Std over all frame-pair errors of several sequences, with a
    block bootstrap interval: sequences (blocks) are drawn with replacement and their errors
    pooled, as many times as ``resamples``.

    Args:
        errors_per_sequence: one 1-D array of per-pair errors per sequence.
    """
    _check(level, resamples)
    blocks = [_values(e, "per-pair errors") for e in errors_per_sequence]
    blocks = [b for b in blocks if len(b)]
    method = "block bootstrap over sequences (pooled frame pairs)"
    if not blocks:
        nan = Interval(float("nan"), float("nan"), float("nan"), 0, level, resamples, seed, method)
        return PooledInterval(nan, nan, nan, nan)
    count = np.array([len(b) for b in blocks], dtype=np.float64)
    s1 = np.array([b.sum() for b in blocks])
    s2 = np.array([np.square(b).sum() for b in blocks])
    peak = np.array([b.max() for b in blocks])
    idx = np.arange(len(blocks))

    def pooled(which):
        def stat(i, axis=-1):
            i = np.asarray(i, dtype=np.intp)
            pairs = count[i].sum(axis)
            m1, m2 = s1[i].sum(axis) / pairs, s2[i].sum(axis) / pairs  # pooled mean and mean square
            if which == "rmse":
                return np.sqrt(m2)
            if which == "mean":
                return m1
            if which == "std":  # population std over the pooled pairs (numpy's / evo's ddof=0)
                return np.sqrt(np.maximum(m2 - m1**2, 0.0))
            return peak[i].max(axis)
        return stat

    out = {}
    for which in ("rmse", "max", "mean", "std"):
        stat = pooled(which)
        low, high = _bootstrap((idx,), stat, paired=False, level=level, resamples=resamples, seed=seed)
        out[which] = Interval(float(stat(idx)), low, high, len(blocks), level, int(resamples), int(seed), method)
    return PooledInterval(**out)


def paired_comparison(a: dict, b: dict, name_a: str = "A", name_b: str = "B", level: float = DEFAULT_LEVEL,
                      resamples: int = DEFAULT_RESAMPLES, seed: int = DEFAULT_SEED) -> PairedComparison:
    """Compare two methods over the same sequences (lower is better).

    Args:
        a, b: sequence name -> per-sequence value (e.g. RPE RMSE); a value of None or NaN means
            the method has no number there (NR, failed). Sequences missing or without a number on
            one side are reported in ``only_a`` / ``only_b`` and used on neither side.
    """
    _check(level, resamples)

    def usable(d):
        return {k: float(v) for k, v in d.items() if v is not None and np.isfinite(float(v))}

    ua, ub = usable(a), usable(b)
    names = tuple(k for k in a if k in ua and k in ub) + tuple(k for k in b if k in ua and k in ub and k not in a)
    only_a = tuple(k for k in ua if k not in ub)
    only_b = tuple(k for k in ub if k not in ua)
    xa = np.array([ua[k] for k in names], dtype=np.float64)
    xb = np.array([ub[k] for k in names], dtype=np.float64)
    d = xa - xb
    diff = bootstrap_mean(d, level, resamples, seed)
    diff = Interval(diff.estimate, diff.low, diff.high, diff.n, level, int(resamples), int(seed),
                    "percentile bootstrap of the mean paired difference over sequences")
    wins = int(np.sum(d < -TIE_TOLERANCE))
    losses = int(np.sum(d > TIE_TOLERANCE))
    ties = len(d) - wins - losses
    p = _wilcoxon(d)
    if diff.defined and diff.high < 0:
        verdict = f"{name_a} ahead"
    elif diff.defined and diff.low > 0:
        verdict = f"{name_b} ahead"
    else:
        verdict = "tied"
    return PairedComparison(name_a, name_b, diff, wins, ties, losses, p, verdict, names, only_a, only_b,
                            float(xa.mean()) if len(xa) else float("nan"),
                            float(xb.mean()) if len(xb) else float("nan"))


def paired_ratio(a: dict, b: dict, level: float = DEFAULT_LEVEL, resamples: int = DEFAULT_RESAMPLES,
                 seed: int = DEFAULT_SEED) -> tuple[Interval, tuple]:
    """``mean(a) / mean(b)`` over the sequences both have a number for, with its interval.

    Args:
        a, b: sequence name -> per-sequence value (e.g. RPE RMSE under a fault, and clean); None /
            NaN: no number (NR, failed), and the sequence is used on neither side.

    Returns:
        ``(interval, sequences)``: the ratio of the means with the percentile bootstrap interval of
        that ratio, resampling the paired sequences (each draw keeps a sequence's two values
        together), and the paired sequence names. NaN interval with fewer than 2 pairs; NaN
        ratio when ``mean(b)`` is 0.
    """
    _check(level, resamples)

    def usable(d):
        return {k: float(v) for k, v in d.items() if v is not None and np.isfinite(float(v))}

    ua, ub = usable(a), usable(b)
    names = tuple(k for k in a if k in ua and k in ub)
    xa = np.array([ua[k] for k in names], dtype=np.float64)
    xb = np.array([ub[k] for k in names], dtype=np.float64)
    method = "paired percentile bootstrap of the ratio of means over sequences"
    if len(names) == 0 or not np.mean(xb) > 0:
        return Interval(float("nan"), float("nan"), float("nan"), len(names), level, int(resamples), int(seed),
                        method), names

    def ratio(u, v, axis=-1):
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.mean(u, axis=axis) / np.mean(v, axis=axis)

    low, high = _bootstrap((xa, xb), ratio, paired=True, level=level, resamples=resamples, seed=seed)
    return Interval(float(ratio(xa, xb)), low, high, len(names), level, int(resamples), int(seed), method), names


def _wilcoxon(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p of paired differences ``d`` (zeros dropped); NaN when none is left."""
    if len(d) == 0 or np.all(np.abs(d) <= TIE_TOLERANCE):
        return float("nan")
    return float(sps.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


def condition_effect(values_a, values_b, method: str = "", a: str = "A", b: str = "B", keys_a=None, keys_b=None,
                     level: float = DEFAULT_LEVEL, resamples: int = DEFAULT_RESAMPLES,
                     seed: int = DEFAULT_SEED) -> ConditionEffect:
    """Condition ``b`` minus condition ``a`` of one method's per-sequence values.

    Args:
        values_a, values_b: per-sequence values in each condition.
        keys_a, keys_b: optional pairing keys of those sequences (e.g. route ids; None entries
            are unpaired). When at least two keys occur in both conditions the effect is paired
            over the common keys (values of a key repeated within a condition are averaged);
            otherwise it is unpaired.
    """
    _check(level, resamples)
    xa, xb = _values(values_a), _values(values_b)
    if keys_a is not None and keys_b is not None:
        ka, kb = _by_key(xa, keys_a), _by_key(xb, keys_b)
        common = tuple(k for k in ka if k in kb)
        if len(common) >= 2:
            d = np.array([kb[k] - ka[k] for k in common])
            iv = bootstrap_mean(d, level, resamples, seed)
            iv = Interval(iv.estimate, iv.low, iv.high, iv.n, level, int(resamples), int(seed),
                          "percentile bootstrap of the mean paired difference over pairing keys")
            return ConditionEffect(method, a, b, iv, True, "wilcoxon signed-rank", _wilcoxon(d), len(common),
                                   len(common), _effect_verdict(iv, b), common)
    if len(xa) == 0 or len(xb) == 0:
        nan = Interval(float("nan"), float("nan"), float("nan"), 0, level, resamples, seed)
        return ConditionEffect(method, a, b, nan, False, "mann-whitney u", float("nan"), len(xa), len(xb),
                               "no difference shown")
    low, high = _bootstrap((xa, xb), lambda u, v, axis: np.mean(v, axis=axis) - np.mean(u, axis=axis), paired=False,
                           level=level, resamples=resamples, seed=seed)
    iv = Interval(float(xb.mean() - xa.mean()), low, high, len(xa) + len(xb), level, int(resamples), int(seed),
                  "percentile bootstrap of the difference of means, each condition resampled on its own")
    p = float(sps.mannwhitneyu(xb, xa, alternative="two-sided").pvalue) if len(xa) and len(xb) else float("nan")
    return ConditionEffect(method, a, b, iv, False, "mann-whitney u", p, len(xa), len(xb), _effect_verdict(iv, b))


def _by_key(values: np.ndarray, keys) -> dict:
    keys = list(keys)
    if len(keys) != len(values):
        raise ConfigError(f"{len(keys)} pairing keys for {len(values)} values")
    groups: dict = {}
    for k, v in zip(keys, values):
        if k is not None and k == k and k != "":  # skip None / NaN / empty keys
            groups.setdefault(k, []).append(v)
    return {k: float(np.mean(v)) for k, v in groups.items()}


def _effect_verdict(iv: Interval, b: str) -> str:
    if iv.defined and iv.low > 0:
        return f"higher in {b}"
    if iv.defined and iv.high < 0:
        return f"lower in {b}"
    return "no difference shown"
