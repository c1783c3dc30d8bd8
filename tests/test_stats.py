"""Bootstrap intervals, paired comparisons and condition effects (vobench.stats) against known
distributions and scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from vobench import stats
from vobench.errors import ConfigError


def test_interval_covers_the_mean_of_a_known_distribution_at_the_nominal_rate():
    # 400 seeded samples of 40 sequence values from a skewed distribution (gamma, mean 2)
    rng = np.random.default_rng(11)
    hits = [stats.bootstrap_mean(rng.gamma(4.0, 0.5, 40), resamples=1000, seed=i).excludes(2.0) is False
            for i in range(400)]
    coverage = float(np.mean(hits))
    assert 0.91 <= coverage <= 0.98, coverage  # nominal 0.95; binomial s.e. ~0.011
    # a 50 % interval covers about half the time: the level is honoured, not just "wide"
    half = np.mean([not stats.bootstrap_mean(rng.gamma(4.0, 0.5, 40), level=0.5, resamples=1000, seed=i).excludes(2.0)
                    for i in range(300)])
    assert 0.4 <= half <= 0.6, half


def test_interval_is_seeded_and_equals_scipy_bootstrap():
    x = np.array([0.11, 0.09, 0.15, 0.12, 0.30, 0.10])
    a, b = stats.bootstrap_mean(x, seed=3), stats.bootstrap_mean(x, seed=3)
    assert a == b and a.seed == 3 and a.resamples == 10_000 and a.n == 6
    ref = sps.bootstrap((x,), np.mean, n_resamples=10_000, confidence_level=0.95, method="percentile",
                        random_state=np.random.default_rng(3)).confidence_interval
    assert (a.low, a.high) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert a.estimate == pytest.approx(x.mean()) and a.low < a.estimate < a.high
    assert stats.bootstrap_mean(x, seed=4) != a
    one = stats.bootstrap_mean([0.2])
    assert one.estimate == 0.2 and not one.defined and one.text() == "0.200 [n/a]"
    with pytest.raises(ConfigError, match="non-finite"):
        stats.bootstrap_mean([0.1, np.nan])
    with pytest.raises(ConfigError, match="confidence level"):
        stats.bootstrap_mean(x, level=95)


def test_block_bootstrap_resamples_whole_sequences():
    rng = np.random.default_rng(5)
    # sequences of different lengths and levels: pairs within a sequence share its level
    blocks = [rng.normal(level, 0.05, size) ** 2 for level, size in ((0.1, 100), (0.5, 30), (0.2, 80), (0.3, 50))]
    pooled = stats.block_bootstrap_pooled(blocks, resamples=2000, seed=1)
    allpairs = np.concatenate(blocks)
    assert pooled.rmse.estimate == pytest.approx(np.sqrt(np.mean(allpairs**2)))
    assert pooled.mean.estimate == pytest.approx(allpairs.mean())
    assert pooled.std.estimate == pytest.approx(allpairs.std())
    assert pooled.max.estimate == allpairs.max() and pooled.rmse.n == 4
    # resampling blocks gives a far wider interval than treating the 260 pairs as independent
    iid = sps.bootstrap((allpairs,), lambda v, axis: np.sqrt(np.mean(v**2, axis=axis)), n_resamples=2000,
                        method="percentile", random_state=np.random.default_rng(1)).confidence_interval
    assert pooled.rmse.high - pooled.rmse.low > 3 * (iid.high - iid.low)
    # identical sequences: every resample is the same pool
    same = stats.block_bootstrap_pooled([np.array([0.1, 0.3])] * 5, resamples=500)
    assert same.rmse.low == pytest.approx(same.rmse.high) == pytest.approx(same.rmse.estimate)


def test_paired_comparison_equals_scipy_on_the_same_vectors():
    rng = np.random.default_rng(2)
    b = rng.uniform(0.1, 0.3, 18)
    a = b - 0.02 + rng.normal(0, 0.02, 18)
    names = [f"s{i}" for i in range(18)]
    res = stats.paired_comparison(dict(zip(names, a)), dict(zip(names, b)), "mcf", "deepvo", seed=9)
    d = a - b
    assert res.n == 18 and res.sequences == tuple(names)
    assert res.difference.estimate == pytest.approx(d.mean())
    assert res.p_wilcoxon == pytest.approx(sps.wilcoxon(a, b).pvalue, rel=1e-12)
    ref = sps.bootstrap((d,), np.mean, n_resamples=10_000, method="percentile",
                        random_state=np.random.default_rng(9)).confidence_interval
    assert (res.difference.low, res.difference.high) == pytest.approx((ref.low, ref.high), rel=1e-12)
    assert (res.wins, res.ties, res.losses) == (int((d < 0).sum()), 0, int((d > 0).sum()))
    assert res.mean_a == pytest.approx(a.mean()) and res.mean_b == pytest.approx(b.mean())
    # the verdict follows the interval alone
    assert res.verdict == ("mcf ahead" if ref.high < 0 else "deepvo ahead" if ref.low > 0 else "tied")
    clear = stats.paired_comparison(dict(zip(names, b - 0.1)), dict(zip(names, b)), "x", "y")
    assert clear.verdict == "x ahead" and clear.wins == 18 and clear.difference.high < 0
    assert stats.paired_comparison(dict(zip(names, b + 0.1)), dict(zip(names, b)), "x", "y").verdict == "y ahead"
    noise = rng.normal(0, 0.05, 18)
    tied = stats.paired_comparison(dict(zip(names, b + noise - noise.mean())), dict(zip(names, b)), "x", "y")
    assert tied.verdict == "tied" and tied.difference.low < 0 < tied.difference.high


def test_a_sequence_missing_on_one_side_is_reported_and_used_on_neither():
    a = {"s1": 0.1, "s2": 0.2, "s3": None, "s4": 0.4, "s5": 0.3}
    b = {"s1": 0.2, "s2": 0.1, "s3": 0.5, "s5": float("nan"), "s6": 0.9}
    res = stats.paired_comparison(a, b, "a", "b")
    assert res.sequences == ("s1", "s2") and res.n == 2
    assert res.only_a == ("s4", "s5") and res.only_b == ("s3", "s6")
    assert res.difference.estimate == pytest.approx(0.0) and res.ties == 0 and (res.wins, res.losses) == (1, 1)
    equal = stats.paired_comparison({"s": 0.1, "t": 0.2}, {"s": 0.1, "t": 0.2})
    assert equal.ties == 2 and np.isnan(equal.p_wilcoxon) and equal.verdict == "tied"


def test_condition_effect_paired_over_routes_or_unpaired_with_its_test():
    rng = np.random.default_rng(4)
    base = rng.uniform(0.1, 0.4, 8)  # 8 routes, each rendered by day and at night
    night = base + 0.05 + rng.normal(0, 0.01, 8)
    routes = [f"r{i}" for i in range(8)]
    paired = stats.condition_effect(base, night, "m", "day", "night", keys_a=routes, keys_b=routes[::-1][::-1])
    assert paired.paired and paired.test == "wilcoxon signed-rank" and paired.keys == tuple(routes)
    assert paired.difference.estimate == pytest.approx(np.mean(night - base))
    assert paired.p_value == pytest.approx(sps.wilcoxon(night - base).pvalue)
    assert paired.verdict == "higher in night" and paired.difference.low > 0
    # pairing follows the key, not the order
    order = rng.permutation(8)
    shuffled = stats.condition_effect(base, night[order], "m", "day", "night", keys_a=routes,
                                      keys_b=[routes[i] for i in order])
    assert shuffled.difference == paired.difference
    # the route-to-route spread hides the effect when the pairing is ignored
    unpaired = stats.condition_effect(base, night, "m", "day", "night")
    assert not unpaired.paired and unpaired.test == "mann-whitney u"
    assert unpaired.p_value == pytest.approx(sps.mannwhitneyu(night, base, alternative="two-sided").pvalue)
    assert unpaired.difference.estimate == pytest.approx(night.mean() - base.mean())
    assert unpaired.difference.high - unpaired.difference.low > 3 * (paired.difference.high - paired.difference.low)
    # keys without overlap: unpaired
    assert not stats.condition_effect(base, night, keys_a=routes, keys_b=[f"x{i}" for i in range(8)]).paired
