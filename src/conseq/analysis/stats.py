"""Statistics over seeds: percentile-bootstrap confidence intervals, IQM, probability of improvement;
and the Wilson score interval of one agent's success over its episodes.

Every interval here is a percentile bootstrap over runs (seeds): resample the runs with
replacement ``reps`` times, recompute the statistic, and take the ``(1 - level) / 2`` and
``(1 + level) / 2`` quantiles. Randomness comes only from an explicit ``numpy.random.Generator``
(pass one, or an integer seed; the default seed is :data:`DEFAULT_SEED`), so a report is
reproducible.

The interquartile mean and the probability of improvement are the point estimates of rliable
(``rliable.metrics.aggregate_iqm`` and ``rliable.metrics.probability_of_improvement``).
``rliable.library.get_interval_estimates`` is not used: it depends on the ``arch`` package, whose
releases do not import against pandas 3; the stratified bootstrap it performs (runs resampled
within each task) is :func:`stratified_bootstrap_ci` below.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
from rliable import metrics as _rly
from scipy.stats import trim_mean

#: Bootstrap resamples of every interval.
DEFAULT_REPS = 2000
#: Seed of the default Generator (a report computed twice gives the same intervals).
DEFAULT_SEED = 12345
#: Coverage of every interval.
LEVEL = 0.95


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(DEFAULT_SEED if rng is None else rng)


@dataclass(frozen=True)
class Estimate:
    """A point estimate with a confidence interval [low, high] from ``n`` runs."""

    value: float
    low: float
    high: float
    n: int

    @property
    def defined(self) -> bool:
        return bool(np.isfinite(self.value))

    def format(self, scale: float = 1.0, digits: int = 1, unit: str = "") -> str:
        """'97.0 [93.1, 99.2] %' style text; '–' when undefined; no interval for one run."""
        if not self.defined:
            return "–"
        v, lo, hi = (x * scale for x in (self.value, self.low, self.high))
        text = f"{v:.{digits}f}"
        if self.n > 1 and np.isfinite(lo) and np.isfinite(hi):
            text += f" [{lo:.{digits}f}, {hi:.{digits}f}]"
        return text + unit


NAN_ESTIMATE = Estimate(float("nan"), float("nan"), float("nan"), 0)


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    statistic: Callable[[np.ndarray], float] = np.mean,
    reps: int = DEFAULT_REPS,
    level: float = LEVEL,
    rng: np.random.Generator | int | None = None,
) -> Estimate:
    """Percentile-bootstrap interval of ``statistic`` (default: the mean) of per-seed ``values``.

    NaN values (for example a seed that never converged) are dropped first; ``n`` counts the rest.
    With no values the estimate is NaN; with one value the interval is that value.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return NAN_ESTIMATE
    point = float(statistic(x))
    if x.size == 1:
        return Estimate(point, point, point, 1)
    gen = _rng(rng)
    idx = gen.integers(0, x.size, size=(reps, x.size))
    if statistic is np.mean:
        boots = x[idx].mean(axis=1)
    else:
        boots = np.array([statistic(x[i]) for i in idx])
    low, high = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    return Estimate(point, float(low), float(high), int(x.size))


def wilson_ci(successes: int, trials: int, level: float = LEVEL) -> Estimate:
    """Wilson score interval of a success rate ``successes / trials`` (``n`` = trials): one
    agent's success over independent episodes, a binomial proportion. Unlike a bootstrap over the
    episodes it does not shrink to a point at 0% or 100% (1000 of 1000: [99.6, 100] %), and it
    keeps its coverage for rates near either end. No trials: NaN."""
    if trials <= 0:
        return NAN_ESTIMATE
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must be in [0, {trials}], got {successes}")
    z = NormalDist().inv_cdf((1 + level) / 2)
    p, z2 = successes / trials, z * z
    denominator = 1 + z2 / trials
    centre = (p + z2 / (2 * trials)) / denominator
    half = z * np.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / denominator
    return Estimate(float(p), float(max(0.0, centre - half)), float(min(1.0, centre + half)), int(trials))


@dataclass(frozen=True)
class Band:
    """A curve over seeds: the mean over seeds and its pointwise bootstrap interval, each (T,)."""

    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: int


def _resampled_means(curves: np.ndarray, reps: int, gen: np.random.Generator) -> np.ndarray:
    """(reps, T) means of curves (S, T) over seeds resampled with replacement."""
    s = curves.shape[0]
    counts = np.stack([np.bincount(gen.integers(0, s, size=s), minlength=s) for _ in range(reps)])
    return (counts / s) @ curves


def bootstrap_curve(
    curves: np.ndarray,
    reps: int = DEFAULT_REPS,
    level: float = LEVEL,
    rng: np.random.Generator | int | None = None,
) -> Band:
    """Mean over seeds of ``curves`` (seeds x T) with a pointwise percentile-bootstrap band.

    The same resampled seed sets are used at every point, so the band is that of whole runs.
    """
    c = np.asarray(curves, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] == 0:
        raise ValueError(f"curves must have shape (seeds, T) with at least one seed, got {c.shape}")
    mean = c.mean(axis=0)
    if c.shape[0] == 1:
        return Band(mean, mean.copy(), mean.copy(), 1)
    boots = _resampled_means(c, reps, _rng(rng))
    low, high = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2], axis=0)
    return Band(mean, low, high, c.shape[0])


def bootstrap_difference_curve(
    curves_x: np.ndarray,
    curves_y: np.ndarray,
    reps: int = DEFAULT_REPS,
    level: float = LEVEL,
    rng: np.random.Generator | int | None = None,
) -> Band:
    """Mean(x) - mean(y) of two sets of curves (seeds x T each; T must agree), with a band from
    resampling the seeds of x and of y independently (the runs of two variants are independent)."""
    x = np.asarray(curves_x, dtype=np.float64)
    y = np.asarray(curves_y, dtype=np.float64)
    if x.shape[1:] != y.shape[1:]:
        raise ValueError(f"curves must have the same length, got {x.shape} and {y.shape}")
    gen = _rng(rng)
    mean = x.mean(axis=0) - y.mean(axis=0)
    if x.shape[0] == 1 and y.shape[0] == 1:
        return Band(mean, mean.copy(), mean.copy(), 1)
    boots = _resampled_means(x, reps, gen) - _resampled_means(y, reps, gen)
    low, high = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2], axis=0)
    return Band(mean, low, high, min(x.shape[0], y.shape[0]))


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean (mean of the middle 50% of all scores; rliable's aggregate_iqm)."""
    x = np.asarray(scores, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(_rly.aggregate_iqm(x)) if x.size else float("nan")


def _resampled_iqm(x: np.ndarray) -> np.ndarray:
    """:func:`iqm` of every resample of finite scores (R, runs, tasks) at once: (R,). The same
    trimmed mean as rliable's (scipy's ``trim_mean``), taken along each resample's scores."""
    return trim_mean(x.reshape(x.shape[0], -1), proportiontocut=0.25, axis=1)


def probability_of_improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """P(X > Y): the probability that a run of X scores higher than a run of Y (ties count one
    half), averaged over tasks; scores are (runs,) or (runs x tasks) (rliable's definition)."""
    x = np.asarray(scores_x, dtype=np.float64)
    y = np.asarray(scores_y, dtype=np.float64)
    x = x[:, None] if x.ndim == 1 else x
    y = y[:, None] if y.ndim == 1 else y
    return float(_rly.probability_of_improvement(x, y))


def _pairwise_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The Mann-Whitney form of :func:`probability_of_improvement` for every resample at once:
    x (R, runs of X, tasks), y (R, runs of Y, tasks) -> (R,) (equal to rliable's value)."""
    gt = (x[:, :, None, :] > y[:, None, :, :]).mean(axis=(1, 2))
    eq = (x[:, :, None, :] == y[:, None, :, :]).mean(axis=(1, 2))
    return np.mean(gt + 0.5 * eq, axis=1)


def stratified_bootstrap_ci(
    statistic: Callable[..., np.ndarray],
    *score_sets: np.ndarray,
    reps: int = DEFAULT_REPS,
    level: float = LEVEL,
    rng: np.random.Generator | int | None = None,
) -> Estimate:
    """Percentile interval of ``statistic`` of the score sets, each (runs x tasks) (or (runs,)),
    whose runs are resampled with replacement within each task and each set independently —
    rliable's stratified bootstrap.

    ``statistic`` takes every resample at once: one array (R, runs, tasks) per set, returning (R,);
    the point estimate is its value on the sets themselves (R = 1). The resamples are drawn one
    after the other, set by set, and the statistic is computed on all of them together."""
    sets = [np.asarray(s, dtype=np.float64) for s in score_sets]
    sets = [s[:, None] if s.ndim == 1 else s for s in sets]
    if any(s.shape[0] == 0 for s in sets):
        return NAN_ESTIMATE
    point = float(statistic(*(s[None] for s in sets))[0])
    n = min(s.shape[0] for s in sets)
    if all(s.shape[0] == 1 for s in sets):
        return Estimate(point, point, point, n)
    gen = _rng(rng)
    picks = [np.empty((reps, *s.shape), dtype=np.int64) for s in sets]
    for r in range(reps):
        for s, pick in zip(sets, picks):
            pick[r] = gen.integers(0, s.shape[0], size=s.shape)
    resamples = [np.take_along_axis(s[None], pick, axis=1) for s, pick in zip(sets, picks)]
    boots = np.asarray(statistic(*resamples))
    if boots.shape != (reps,):
        raise ValueError(f"the statistic gave shape {boots.shape} for {reps} resamples, not ({reps},)")
    low, high = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    return Estimate(point, float(low), float(high), n)


def iqm_ci(
    scores: np.ndarray,
    reps: int = DEFAULT_REPS,
    level: float = LEVEL,
    rng: np.random.Generator | int | None = None,
) -> Estimate:
    """IQM of ``scores`` (runs x tasks, or runs,) with a stratified-bootstrap interval."""
    x = np.asarray(scores, dtype=np.float64)
    x = x[:, None] if x.ndim == 1 else x
    x = x[np.isfinite(x).all(axis=1)]
    return stratified_bootstrap_ci(_resampled_iqm, x, reps=reps, level=level, rng=rng)


def probability_of_improvement_ci(
    scores_x: np.ndarray,
    scores_y: np.ndarray,
    reps: int = DEFAULT_REPS,
    level: float = LEVEL,
    rng: np.random.Generator | int | None = None,
) -> Estimate:
    """P(X > Y) with a stratified-bootstrap interval (runs of X and of Y resampled independently)."""
    x = np.asarray(scores_x, dtype=np.float64)
    y = np.asarray(scores_y, dtype=np.float64)
    x = x[:, None] if x.ndim == 1 else x
    y = y[:, None] if y.ndim == 1 else y
    x = x[np.isfinite(x).all(axis=1)]
    y = y[np.isfinite(y).all(axis=1)]
    if len(x) == 0 or len(y) == 0:
        return NAN_ESTIMATE
    est = stratified_bootstrap_ci(_pairwise_improvement, x, y, reps=reps, level=level, rng=rng)
    return Estimate(probability_of_improvement(x, y), est.low, est.high, est.n)


def rolling_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` entries along the last axis (fewer at the start)."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape[-1] == 0:
        return a
    csum = np.concatenate([np.zeros(a.shape[:-1] + (1,)), np.cumsum(a, axis=-1)], axis=-1)
    idx = np.arange(1, a.shape[-1] + 1)
    start = np.maximum(idx - window, 0)
    return (csum[..., idx] - csum[..., start]) / (idx - start)
