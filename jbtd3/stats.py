"""Reporting statistics over seeds (docs/algorithm.md section 3), on host numpy arrays.

`summarize` is the paper's statistic (mean +- std over seeds of each seed's max
evaluation return) with the TD3 paper's and the final evaluation. Beside it, the
statistics of Agarwal et al. (2021), "Deep RL at the edge of the statistical
precipice", which can say something with 10 seeds:

  iqm                         interquartile mean: the mean of the middle 50% of the
                              values (scipy.stats.trim_mean, 25% cut at each end)
  probability_of_improvement  P(X > Y) + 0.5 P(X = Y) for a seed X of one algorithm
                              and a seed Y of another: the Mann-Whitney U / (n m)
  iqm_with_ci, improvement_with_ci
                              the same with a 95% percentile-bootstrap interval
                              (scipy.stats.bootstrap, each sample resampled on its
                              own: paired=False). Given several tasks (envs), the
                              resampling is stratified: seeds are resampled within
                              each task and algorithm.

Pure functions, no printing. Inputs must be finite (`finite` drops the seeds that
are not, e.g. a diverged seed's NaN), except in the probability of improvement, which
ranks a diverged seed below every finite one (`lowest_for_diverged`: such a seed is the
worst outcome, not a missing one, so that an algorithm is not scored on the seeds that
survived alone).
"""

from __future__ import annotations

import inspect

import numpy as np
import scipy.stats

TRIM = 0.25  # cut at each end for the IQM
REPS = 10_000  # bootstrap resamples
LEVEL = 0.95  # confidence level of the intervals
BATCH_CELLS = 1 << 23  # values a statistic's call may hold per sample pair (64 MiB of float64)


def summarize(curves) -> dict:
    """curves: [seeds, evaluations] mean eval return of each seed at each eval.

    table1: mean +- std over seeds of each seed's max (the paper's "average of
    the max"); max_of_mean: max over time of the seed-mean curve (TD3 paper);
    final: mean +- std of the last evaluation. std is the population std.
    """
    c = np.asarray(curves, dtype=np.float64)
    per_seed_max = c.max(axis=1)
    return {
        "per_seed_max": per_seed_max.tolist(),
        "per_seed_final": c[:, -1].tolist(),
        "table1_mean": float(per_seed_max.mean()),
        "table1_std": float(per_seed_max.std()),
        "max_of_mean": float(c.mean(axis=0).max()),
        "final_mean": float(c[:, -1].mean()),
        "final_std": float(c[:, -1].std()),
    }


def episode_stats(returns) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, std, faults) over the last axis of evaluation episodes' returns
    [..., episodes], the mean and the population std over the finite returns only;
    faults: how many were not finite. With finite parameters a policy's actions are
    finite and bounded, so a non-finite episode is the simulator's (its state went
    NaN: a fault of a coarse solver preset, not the policy's return); where no
    episode is finite (a diverged policy's NaN actions) mean and std are NaN."""
    r = np.asarray(returns, dtype=np.float64)
    ok = np.isfinite(r)
    n = ok.sum(axis=-1)
    mean = np.where(ok, r, 0.0).sum(axis=-1) / np.maximum(n, 1)
    var = np.where(ok, (r - mean[..., None]) ** 2, 0.0).sum(axis=-1) / np.maximum(n, 1)
    none = n == 0
    return (np.where(none, np.nan, mean), np.where(none, np.nan, np.sqrt(var)),
            r.shape[-1] - n)


def finite(x) -> np.ndarray:
    """The finite values of a 1-D sample (float64)."""
    x = np.asarray(x, dtype=np.float64).ravel()
    return x[np.isfinite(x)]


def lowest_for_diverged(x) -> np.ndarray:
    """A 1-D sample (float64) with each non-finite value (a diverged seed's NaN or
    inf) as -inf: in probability_of_improvement below every finite value and tied
    with another diverged seed."""
    x = np.asarray(x, dtype=np.float64).ravel()
    return np.where(np.isfinite(x), x, -np.inf)


def iqm(x, axis: int = -1):
    """Interquartile mean along `axis`: the mean after cutting int(0.25 n) values
    at each end of the sorted sample."""
    return scipy.stats.trim_mean(np.asarray(x, dtype=np.float64), TRIM, axis=axis)


def probability_of_improvement(x, y, axis: int = -1):
    """P(X > Y) + 0.5 P(X = Y), X uniform over the values of x, Y over those of y
    (along `axis`; other axes broadcast): the Mann-Whitney U statistic of x over
    y divided by n m."""
    x = np.moveaxis(np.asarray(x, dtype=np.float64), axis, -1)[..., :, None]
    y = np.moveaxis(np.asarray(y, dtype=np.float64), axis, -1)[..., None, :]
    return ((x > y) + 0.5 * (x == y)).mean(axis=(-2, -1))


def _tasks(samples, lowest: bool = False) -> list[np.ndarray]:
    """One sample (a 1-D array) or a list of them (one per task) as a list. Finite
    values only; with `lowest`, -inf too (lowest_for_diverged)."""
    if isinstance(samples, np.ndarray) or not samples or np.isscalar(samples[0]):
        samples = [samples]
    out = [np.asarray(s, dtype=np.float64).ravel() for s in samples]
    if not all((np.isfinite(s) | (lowest & (s == -np.inf))).all() for s in out):
        raise ValueError("non-finite values: drop them first (stats.finite)"
                         + (" or rank them lowest (stats.lowest_for_diverged)" * lowest))
    if any(s.size == 0 for s in out):
        raise ValueError("an empty sample")
    return out


def _rng_arg(seed: int) -> dict:
    # scipy >= 1.15 takes `rng`; older versions the same Generator as `random_state`
    key = "rng" if "rng" in inspect.signature(scipy.stats.bootstrap).parameters else "random_state"
    return {key: np.random.default_rng(seed)}


def bootstrap_interval(samples: list, statistic, reps: int = REPS, seed: int = 0,
                       level: float = LEVEL, cells: int | None = None) -> tuple[float, float]:
    """Percentile interval of `statistic(*samples, axis=-1)` (vectorized over
    leading axes) by scipy.stats.bootstrap, every sample resampled on its own
    (paired=False) with `reps` resamples from np.random.default_rng(seed).
    (nan, nan) where a sample has fewer than 2 values. The resamples are drawn and
    scored in batches small enough that the statistic holds about BATCH_CELLS
    values (one batch, the same draws, where all of them fit); `cells`: the values
    it holds per resample (default: the largest sample's length squared, as the
    probability of improvement's n x m comparisons)."""
    if any(len(s) < 2 for s in samples):
        return float("nan"), float("nan")
    cells = cells or max(len(s) for s in samples) ** 2
    batch = max(1, min(reps, BATCH_CELLS // cells))
    res = scipy.stats.bootstrap(tuple(samples), statistic, n_resamples=reps, vectorized=True,
                                paired=False, axis=-1, confidence_level=level,
                                method="percentile", batch=batch, **_rng_arg(seed))
    ci = res.confidence_interval
    return float(ci.low), float(ci.high)


def _pooled_iqm(*tasks, axis=-1):
    return iqm(np.concatenate(tasks, axis=axis), axis=axis)


def iqm_with_ci(scores, reps: int = REPS, seed: int = 0, level: float = LEVEL) -> dict:
    """{"value", "low", "high"}: the IQM of `scores` and its bootstrap interval.
    `scores`: one task's values (1-D), or a list of tasks' values: the IQM of all
    of them, resampled within each task (stratified; the scores of different
    tasks must be on one scale, e.g. normalized)."""
    tasks = _tasks(scores)
    low, high = bootstrap_interval(tasks, _pooled_iqm, reps, seed, level,
                                   cells=sum(len(t) for t in tasks))
    return {"value": float(_pooled_iqm(*tasks)), "low": low, "high": high}


def interval_text(d: dict, digits: int) -> str:
    """'value [low, high]' of an interval dict ({"value", "low", "high"}) at `digits`
    decimals; a NaN bound (too few finite seeds to resample) reads n/a."""
    lo, hi = (f"{v:.{digits}f}" if v == v else "n/a" for v in (d["low"], d["high"]))
    return f"{d['value']:.{digits}f} [{lo}, {hi}]"


def improvement_with_ci(x, y, reps: int = REPS, seed: int = 0, level: float = LEVEL) -> dict:
    """{"value", "low", "high"}: the probability of improvement of x over y and its
    bootstrap interval. x, y: one task's values (1-D each), or lists of tasks'
    values (x[m] and y[m] of task m): the mean over tasks of each task's
    probability, seeds resampled within each task and algorithm (stratified).
    Finite values, or -inf for a diverged seed (lowest_for_diverged)."""
    xs, ys = _tasks(x, lowest=True), _tasks(y, lowest=True)
    if len(xs) != len(ys):
        raise ValueError(f"{len(xs)} tasks of x, {len(ys)} of y")

    def stat(*samples, axis=-1):
        pairs = zip(samples[0::2], samples[1::2])
        return np.mean([probability_of_improvement(a, b, axis) for a, b in pairs], axis=0)

    samples = [s for pair in zip(xs, ys) for s in pair]
    low, high = bootstrap_interval(samples, stat, reps, seed, level)
    return {"value": float(stat(*samples)), "low": low, "high": high}


def reliable(per_seed_final, per_seed_max, reps: int = REPS, seed: int = 0,
             level: float = LEVEL) -> dict:
    """The IQM of the final and of the max evaluation returns over the finite
    seeds, with bootstrap intervals: {"iqm_final": {...}, "iqm_max": {...},
    "seeds_used": n}."""
    final, best = np.asarray(per_seed_final, float), np.asarray(per_seed_max, float)
    ok = np.isfinite(final) & np.isfinite(best)
    if not ok.any():
        nan = {"value": float("nan"), "low": float("nan"), "high": float("nan")}
        return {"iqm_final": nan, "iqm_max": dict(nan), "seeds_used": 0}
    return {"iqm_final": iqm_with_ci(final[ok], reps, seed, level),
            "iqm_max": iqm_with_ci(best[ok], reps, seed, level),
            "seeds_used": int(ok.sum())}
