"""Statistics that put the paper's claims to the test: intervals, tests, and verdicts.

Everything here is computed by SciPy (`scipy.stats.bootstrap`, `permutation_test`,
`ttest_ind`, `mannwhitneyu`, `trim_mean`), never by hand-rolled resampling, and every random
draw uses a fixed seed so that a report is the same each time it is rebuilt. One seed of a run
is one sample; with one task per claim, rliable's stratified bootstrap reduces to the
bootstrap over seeds used here. The functions take plain arrays: they never read or train runs.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
ALPHA = 0.05
RNG_SEED = 0
N_RESAMPLES = 4999
"""Bootstrap and permutation resamples: enough for stable 95% bounds, fast for 10 seeds."""

Verdict = Literal["supported", "not supported", "contradicted"]


class Interval(NamedTuple):
    """A point estimate and its 95% bootstrap confidence interval."""

    estimate: float
    low: float
    high: float


def iqm(values: np.ndarray, axis: int = 0) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50% (25% trimmed from each end)."""
    return stats.trim_mean(values, 0.25, axis=axis)


def _mean(values: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(values, axis=axis)


def _iqm_last(values: np.ndarray, axis: int = -1) -> np.ndarray:
    return iqm(values, axis=axis)


def _bootstrap(samples: tuple[np.ndarray, ...], statistic: Callable, estimate: float) -> Interval:
    """BCa interval; percentile where BCa is undefined (e.g. 2 seeds); a point if no spread."""
    if not np.isfinite(estimate):
        return Interval(estimate, np.nan, np.nan)
    if all(np.ptp(s) == 0 for s in samples):
        return Interval(estimate, estimate, estimate)
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            # BCa warns (and returns NaN) when its jackknife degenerates; we fall back instead.
            warnings.simplefilter("ignore")
            result = stats.bootstrap(samples, statistic, vectorized=True, method=method,
                                     confidence_level=CONFIDENCE, n_resamples=N_RESAMPLES,
                                     rng=np.random.default_rng(RNG_SEED))
        low, high = result.confidence_interval
        if np.isfinite(low) and np.isfinite(high):
            return Interval(estimate, float(low), float(high))
    return Interval(estimate, np.nan, np.nan)


def mean_ci(values: Sequence[float]) -> Interval:
    """Mean over seeds with its 95% bootstrap interval."""
    x = np.asarray(values, dtype=float)
    return _bootstrap((x,), _mean, float(np.mean(x)))


def iqm_ci(values: Sequence[float]) -> Interval:
    """Interquartile mean over seeds with its 95% bootstrap interval."""
    x = np.asarray(values, dtype=float)
    return _bootstrap((x,), _iqm_last, float(iqm(x)))


def _poi(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    u = stats.mannwhitneyu(x, y, axis=axis, method="asymptotic").statistic
    return u / (x.shape[axis] * y.shape[axis])


def probability_of_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X > Y) + ½ P(X = Y) over all pairs: the Mann–Whitney U of x divided by n·m."""
    return float(_poi(np.asarray(x, dtype=float), np.asarray(y, dtype=float)))


def probability_of_improvement_ci(x: Sequence[float], y: Sequence[float]) -> Interval:
    """Probability of improvement of x over y, with the 95% bootstrap interval (each resampled)."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    return _bootstrap((xs, ys), _poi, probability_of_improvement(xs, ys))


def _ratio_of_means(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.mean(x, axis=axis) / np.mean(y, axis=axis)


def ratio_of_means_ci(x: Sequence[float], y: Sequence[float]) -> Interval:
    """mean(x) / mean(y), with its 95% bootstrap interval (each group resampled)."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    return _bootstrap((xs, ys), _ratio_of_means, float(_ratio_of_means(xs, ys)))


def _difference_of_means(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def permutation_p(x: Sequence[float], y: Sequence[float]) -> float:
    """Two-sided permutation-test p-value of mean(x) − mean(y) (exact when few seeds)."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if np.ptp(np.concatenate([xs, ys])) == 0:
        return 1.0  # every permutation gives the same difference, 0
    result = stats.permutation_test((xs, ys), _difference_of_means, vectorized=True,
                                    n_resamples=N_RESAMPLES, alternative="two-sided",
                                    rng=np.random.default_rng(RNG_SEED))
    return float(result.pvalue)


def welch_p(x: Sequence[float], y: Sequence[float]) -> float:
    """Two-sided Welch's t-test p-value (NaN when it is undefined, e.g. no spread at all)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zero variance: SciPy warns and returns NaN
        return float(stats.ttest_ind(x, y, equal_var=False).pvalue)


def verdict(effect_direction_claimed: int, estimate: float, p_value: float,
            alpha: float = ALPHA) -> Verdict:
    """Supported: significant in the claimed direction (+1: x > y, −1: x < y); contradicted:
    significant in the opposite direction; otherwise not supported."""
    if effect_direction_claimed not in (1, -1):
        raise ValueError(f"effect_direction_claimed must be +1 or -1, "
                         f"got {effect_direction_claimed!r}")
    if not (np.isfinite(p_value) and np.isfinite(estimate)) or p_value >= alpha or estimate == 0:
        return "not supported"
    return "supported" if np.sign(estimate) == effect_direction_claimed else "contradicted"


@dataclass(frozen=True)
class Comparison:
    """Group x (the claim's subject) against group y (its baseline), one value per seed."""

    mean_x: Interval
    mean_y: Interval
    iqm_x: Interval
    iqm_y: Interval
    improvement: Interval
    """Probability of improvement P(x > y) + ½ P(x = y), with its interval."""
    permutation_p: float
    welch_p: float
    direction: int
    """The claimed direction: +1 if the claim is x > y, −1 if x < y."""
    verdict: Verdict
    """From the difference of means and the permutation test at ALPHA."""


def compare(x: Sequence[float], y: Sequence[float], *, direction: int) -> Comparison:
    """Every statistic of one claim's row; the verdict uses the permutation test."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    p_perm = permutation_p(xs, ys)
    return Comparison(
        mean_x=mean_ci(xs), mean_y=mean_ci(ys), iqm_x=iqm_ci(xs), iqm_y=iqm_ci(ys),
        improvement=probability_of_improvement_ci(xs, ys), permutation_p=p_perm,
        welch_p=welch_p(xs, ys), direction=direction,
        verdict=verdict(direction, float(np.mean(xs) - np.mean(ys)), p_perm))


def episodes_to_threshold(returns_sequence: Sequence[float], threshold: float) -> int | None:
    """The first episode (1-based) from which every later return is >= threshold; None if never.

    E.g. [-10, -5, -1, -3, -1, -1] with threshold -2 → 5 (episode 4 dips below).
    """
    below = np.flatnonzero(np.asarray(returns_sequence, dtype=float) < threshold)
    if below.size == 0:
        return 1
    first_stable = int(below[-1]) + 2  # the episode after the last one below
    return first_stable if first_stable <= len(returns_sequence) else None


def censor(values: Sequence[int | None], num_episodes: Sequence[int]) -> tuple[np.ndarray, int]:
    """Seeds that never reach the threshold count as (their number of episodes + 1).

    Returns the values as floats and how many seeds were censored.
    """
    filled = [n + 1 if v is None else v for v, n in zip(values, num_episodes, strict=True)]
    return np.asarray(filled, dtype=float), sum(v is None for v in values)


def threshold(random_return: float, optimal_return: float, fraction: float) -> float:
    """The return `fraction` of the way from the random policy's to the optimum."""
    return random_return + fraction * (optimal_return - random_return)


def band(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) of [seeds, points] curves with a 95% percentile-bootstrap band.

    Percentile, vectorised over points, so that thousands of episodes take well under a second.
    """
    curves = np.asarray(curves, dtype=float)
    mean = curves.mean(axis=0)
    if curves.shape[0] < 2:
        return mean, mean, mean
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # points where every seed agrees give a degenerate band
        result = stats.bootstrap((curves,), _mean, axis=0, vectorized=True, method="percentile",
                                 n_resamples=999, batch=100, confidence_level=CONFIDENCE,
                                 rng=np.random.default_rng(RNG_SEED))
    low, high = result.confidence_interval
    return mean, np.where(np.isfinite(low), low, mean), np.where(np.isfinite(high), high, mean)
