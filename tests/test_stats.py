"""jbtd3.stats against hand computations and plain loops.

The bootstrap oracles redo scipy.stats.bootstrap's resampling by hand: with
batch=None it draws, from np.random.default_rng(seed), one [reps, n] index array
per sample, in the order of the samples, and the percentile interval is the
linear-interpolated 2.5% and 97.5% quantiles of the statistic over the resamples.
"""

import math

import numpy as np
import pytest
import scipy.stats

from jbtd3 import stats


def hand_iqm(x):
    """Sort, drop floor(n/4) at each end, average the rest."""
    x = sorted(x)
    k = int(0.25 * len(x))
    mid = x[k:len(x) - k]
    return sum(mid) / len(mid)


def hand_poi(x, y):
    total = 0.0
    for a in x:
        for b in y:
            total += 1.0 if a > b else 0.5 if a == b else 0.0
    return total / (len(x) * len(y))


def loop_interval(values):
    return tuple(np.quantile(values, [0.025, 0.975]))


def test_iqm_by_hand():
    assert stats.iqm(np.arange(1.0, 9.0)) == 4.5  # mean of 3, 4, 5, 6
    x = np.array([7.0, -3.0, 100.0, 2.0, 2.0, 5.0, -50.0, 8.0, 1.0, 4.0])  # 10 seeds: middle 6
    assert stats.iqm(x) == pytest.approx((1 + 2 + 2 + 4 + 5 + 7) / 6)
    assert stats.iqm(x) == pytest.approx(hand_iqm(x))
    assert stats.iqm([1.0, 2.0, 9.0]) == 4.0  # n < 4: nothing is cut
    rows = np.stack([x, x[::-1] * 2])
    np.testing.assert_allclose(stats.iqm(rows, axis=-1), [hand_iqm(x), 2 * hand_iqm(x)])


def test_iqm_interval_is_the_plain_loop_bootstrap():
    x = np.array([3.0, 9.0, 1.0, 4.0, 4.0, 12.0, -2.0, 6.0, 5.0, 0.0])
    reps, seed = 2000, 7
    got = stats.iqm_with_ci(x, reps=reps, seed=seed)
    idx = np.random.default_rng(seed).integers(0, len(x), (reps, len(x)))
    dist = [hand_iqm(x[i]) for i in idx]
    assert got["value"] == pytest.approx(hand_iqm(x))
    assert (got["low"], got["high"]) == pytest.approx(loop_interval(dist))
    # bounds that must hold whatever the resamples
    assert x.min() <= got["low"] <= got["value"] <= got["high"] <= x.max()
    assert stats.iqm_with_ci(x, reps=reps, seed=seed) == got  # the seed fixes it
    const = stats.iqm_with_ci(np.full(6, 2.5), reps=100)
    assert const == {"value": 2.5, "low": 2.5, "high": 2.5}


def test_probability_of_improvement_is_the_double_loop():
    rng = np.random.default_rng(1)
    for n, m in ((10, 10), (7, 4), (1, 3)):
        x, y = rng.integers(0, 6, n).astype(float), rng.integers(0, 6, m).astype(float)  # ties
        assert stats.probability_of_improvement(x, y) == pytest.approx(hand_poi(x, y))
        u = scipy.stats.mannwhitneyu(x, y).statistic if n > 1 else None
        if u is not None:
            assert stats.probability_of_improvement(x, y) == pytest.approx(u / (n * m))
    assert stats.probability_of_improvement([2.0, 3.0], [1.0]) == 1.0
    assert stats.probability_of_improvement([1.0, 1.0], [1.0]) == 0.5
    x, y = rng.normal(size=(3, 5)), rng.normal(size=(3, 6))  # batched over a leading axis
    np.testing.assert_allclose(stats.probability_of_improvement(x, y),
                               [hand_poi(a, b) for a, b in zip(x, y)])


def test_improvement_interval_is_the_plain_loop_bootstrap():
    rng = np.random.default_rng(2)
    x, y = rng.normal(1.0, 1.0, 10).round(1), rng.normal(0.0, 1.0, 8).round(1)
    reps, seed = 1500, 3
    got = stats.improvement_with_ci(x, y, reps=reps, seed=seed)
    g = np.random.default_rng(seed)
    ix, iy = g.integers(0, len(x), (reps, len(x))), g.integers(0, len(y), (reps, len(y)))
    dist = [hand_poi(x[a], y[b]) for a, b in zip(ix, iy)]
    assert got["value"] == pytest.approx(hand_poi(x, y))
    assert (got["low"], got["high"]) == pytest.approx(loop_interval(dist))
    assert 0.0 <= got["low"] <= got["value"] <= got["high"] <= 1.0


def test_improvement_over_tasks_resamples_within_each_task():
    """Two envs on very different scales: the aggregate is the mean of the per-env
    probabilities, and every resample draws each env's seeds from that env only."""
    rng = np.random.default_rng(4)
    x1, y1 = rng.normal(0, 1, 6), rng.normal(0.5, 1, 6)
    x2, y2 = rng.normal(1000, 50, 5), rng.normal(900, 50, 7)
    reps, seed = 1000, 5
    got = stats.improvement_with_ci([x1, x2], [y1, y2], reps=reps, seed=seed)
    assert got["value"] == pytest.approx((hand_poi(x1, y1) + hand_poi(x2, y2)) / 2)
    g = np.random.default_rng(seed)
    idx = [g.integers(0, len(s), (reps, len(s))) for s in (x1, y1, x2, y2)]
    dist = [(hand_poi(x1[a], y1[b]) + hand_poi(x2[c], y2[d])) / 2 for a, b, c, d in zip(*idx)]
    assert (got["low"], got["high"]) == pytest.approx(loop_interval(dist))
    # pooled IQM over tasks, stratified the same way
    pooled = stats.iqm_with_ci([x1, x2], reps=reps, seed=seed)
    g = np.random.default_rng(seed)
    i1, i2 = g.integers(0, 6, (reps, 6)), g.integers(0, 5, (reps, 5))
    dist = [hand_iqm(np.concatenate([x1[a], x2[b]])) for a, b in zip(i1, i2)]
    assert pooled["value"] == pytest.approx(hand_iqm(np.concatenate([x1, x2])))
    assert (pooled["low"], pooled["high"]) == pytest.approx(loop_interval(dist))


def test_small_and_bad_samples():
    one = stats.iqm_with_ci([3.0])
    assert one["value"] == 3.0 and np.isnan(one["low"]) and np.isnan(one["high"])
    with pytest.raises(ValueError, match="non-finite"):
        stats.iqm_with_ci([1.0, np.nan, 2.0])
    with pytest.raises(ValueError, match="tasks"):
        stats.improvement_with_ci([[1.0, 2.0]], [[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(stats.finite([1.0, np.nan, np.inf, -2.0]), [1.0, -2.0])
    for empty in ([], np.array([]), [[1.0, 2.0], []]):
        with pytest.raises(ValueError, match="an empty sample"):
            stats.iqm_with_ci(empty)


def test_reliable_uses_the_finite_seeds():
    final = [1.0, 2.0, np.nan, 4.0, 5.0]
    best = [2.0, 3.0, 9.0, 5.0, 6.0]
    r = stats.reliable(final, best, reps=200, seed=0)
    assert r["seeds_used"] == 4
    assert r["iqm_final"]["value"] == pytest.approx(hand_iqm([1, 2, 4, 5]))
    assert r["iqm_max"]["value"] == pytest.approx(hand_iqm([2, 3, 5, 6]))
    assert r["iqm_max"] == stats.iqm_with_ci([2.0, 3.0, 5.0, 6.0], reps=200, seed=0)
    assert stats.reliable([np.nan], [np.nan])["seeds_used"] == 0
    # a seed whose max is NaN (diverged mid-run) but whose final value is finite
    r = stats.reliable([1.0, 2.0, 3.0, 4.0], [2.0, np.nan, 4.0, 5.0], reps=200, seed=0)
    assert r["seeds_used"] == 3
    assert r["iqm_final"]["value"] == pytest.approx((1 + 3 + 4) / 3)  # n = 3: nothing cut
    assert r["iqm_max"]["value"] == pytest.approx((2 + 4 + 5) / 3)
    assert r["iqm_final"] == stats.iqm_with_ci([1.0, 3.0, 4.0], reps=200, seed=0)


def test_summarize_is_the_paper_statistic():
    c = np.array([[0.0, 5.0, 3.0], [1.0, 2.0, 4.0]])
    s = stats.summarize(c)
    assert s["per_seed_max"] == [5.0, 4.0] and s["per_seed_final"] == [3.0, 4.0]
    assert s["table1_mean"] == 4.5 and s["table1_std"] == 0.5
    assert s["max_of_mean"] == 3.5 and s["final_mean"] == 3.5 and s["final_std"] == 0.5


def test_default_resamples_are_the_documented_10000():
    """Every interval without `reps` is the 10,000-resample one (README, compare)."""
    x = np.random.default_rng(3).normal(size=12)
    assert stats.iqm_with_ci(x) == stats.iqm_with_ci(x, reps=10_000)
    assert stats.iqm_with_ci(x) != stats.iqm_with_ci(x, reps=1_000)
    y = x + 0.3
    assert stats.improvement_with_ci(x, y) == stats.improvement_with_ci(x, y, reps=10_000)


def test_a_diverged_seed_ranks_below_every_finite_one():
    """lowest_for_diverged: NaN and +-inf become -inf; in the probability of
    improvement they lose to every finite value and tie with each other (by hand);
    a NaN passed as it is still gets the error."""
    x = stats.lowest_for_diverged([3.0, np.nan, np.inf, -1.0])
    assert x.tolist() == [3.0, -np.inf, -np.inf, -1.0]
    y = [0.0, -np.inf]
    hand = sum((a > b) + 0.5 * (a == b) for a in x for b in y) / 8
    assert hand == pytest.approx((1 + 1 + 0 + 0.5 + 0 + 0.5 + 0 + 1) / 8)
    assert stats.improvement_with_ci(x, y, reps=100)["value"] == pytest.approx(hand)
    with pytest.raises(ValueError, match="lowest_for_diverged"):
        stats.improvement_with_ci([1.0, np.nan], [0.0, 1.0], reps=100)
    with pytest.raises(ValueError, match="stats.finite"):
        stats.iqm_with_ci([1.0, -np.inf], reps=100)


def test_interval_text_by_hand():
    assert stats.interval_text({"value": 0.5, "low": 0.25, "high": 0.756}, 2) == "0.50 [0.25, 0.76]"
    assert stats.interval_text({"value": 3.0, "low": float("nan"), "high": float("nan")},
                               1) == "3.0 [n/a, n/a]"


def test_episode_stats_leave_non_finite_episodes_out_and_count_them():
    rets = np.array([[1.0, 2.0, np.nan, 6.0],  # one episode's physics went NaN
                     [3.0, 3.0, 3.0, 3.0],
                     [np.nan, np.nan, np.inf, np.nan]])  # a diverged policy: none finite
    mean, std, faults = stats.episode_stats(rets)
    for row, m, s, f in zip(rets, mean, std, faults):  # the plain loop
        kept = [float(x) for x in row if math.isfinite(x)]
        assert f == len(row) - len(kept)
        if not kept:
            assert math.isnan(m) and math.isnan(s)
            continue
        mu = sum(kept) / len(kept)
        assert m == pytest.approx(mu)
        assert s == pytest.approx(math.sqrt(sum((x - mu) ** 2 for x in kept) / len(kept)))
    assert faults.tolist() == [1, 0, 4] and mean[0] == 3.0
    # all finite: numpy's own mean and population std
    x = np.random.default_rng(0).normal(size=(5, 10))
    m, s, f = stats.episode_stats(x)
    np.testing.assert_allclose(m, x.mean(axis=1)), np.testing.assert_allclose(s, x.std(axis=1))
    assert not f.any()
