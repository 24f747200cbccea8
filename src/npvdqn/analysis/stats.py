"""Statistics that put the paper's claims to the test: intervals, tests, and verdicts.

Everything here is computed by SciPy (`scipy.stats.bootstrap`, `permutation_test`,
`ttest_ind`, `mannwhitneyu`, `trim_mean`), never by hand-rolled resampling, and every random
draw uses a fixed seed so that a report is the same each time it is rebuilt. One seed of a run
is one sample; with one task per claim, rliable's stratified bootstrap reduces to the
bootstrap over seeds used here. Holm's adjustment, the readings of "the final state" (a
return that stays above a level, a rolling mean, the crossing of the seed-mean curve) and the
TD-target variance algebra of Propositions 1–2 are short arithmetic on top. The functions take
plain arrays: they never read or train runs.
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


def _bootstrap(samples: tuple[np.ndarray, ...], statistic: Callable, estimate: float,
               confidence: float = CONFIDENCE) -> Interval:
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
                                     confidence_level=confidence, n_resamples=N_RESAMPLES,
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


def difference_of_means_ci(x: Sequence[float], y: Sequence[float]) -> Interval:
    """mean(x) − mean(y), with its 95% bootstrap interval (each group resampled)."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    return _bootstrap((xs, ys), _difference_of_means, float(_difference_of_means(xs, ys)))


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
            alpha: float = ALPHA, *, only_censoring: bool = False) -> Verdict:
    """Supported: significant in the claimed direction (+1: x > y, −1: x < y); contradicted:
    significant in the opposite direction; otherwise not supported.

    `only_censoring`: no seed of either group reached the level the measure waits for, so the
    values are censoring values alone (episode counts) and say nothing of the claim: never
    supported or contradicted, whatever the test says.
    """
    if effect_direction_claimed not in (1, -1):
        raise ValueError(f"effect_direction_claimed must be +1 or -1, "
                         f"got {effect_direction_claimed!r}")
    if only_censoring or not (np.isfinite(p_value) and np.isfinite(estimate)):
        return "not supported"
    if p_value >= alpha or estimate == 0:
        return "not supported"
    return "supported" if np.sign(estimate) == effect_direction_claimed else "contradicted"


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjustment of a family of p-values (NaNs stay NaN, out of the family).

    The i-th smallest of m p-values is multiplied by (m − i + 1), made non-decreasing in that
    order and capped at 1; an adjusted p below α rejects with family-wise error at most α.
    E.g. [0.01, 0.04, 0.03] → [0.03, 0.06, 0.06].
    """
    p = np.asarray(p_values, dtype=float)
    adjusted = np.full_like(p, np.nan)
    finite = np.flatnonzero(np.isfinite(p))
    order = finite[np.argsort(p[finite], kind="stable")]
    scaled = p[order] * (len(order) - np.arange(len(order)))
    adjusted[order] = np.minimum(np.maximum.accumulate(scaled), 1.0)
    return adjusted


@dataclass(frozen=True)
class Comparison:
    """Group x (the claim's subject) against group y (its baseline), one value per seed."""

    mean_x: Interval
    """The mean over seeds; for a crossing, the episode where the seed-mean curve crosses."""
    mean_y: Interval
    iqm_x: Interval | None
    """None where there is no per-seed value (a crossing of the seed-mean curve)."""
    iqm_y: Interval | None
    improvement: Interval | None
    """Probability of improvement P(x > y) + ½ P(x = y), with its interval."""
    permutation_p: float
    welch_p: float
    direction: int
    """The claimed direction: +1 if the claim is x > y, −1 if x < y."""
    verdict: Verdict
    """From the difference of mean_x and mean_y and the permutation test at ALPHA."""

    @property
    def difference(self) -> float:
        """mean_x − mean_y: the estimate whose sign the verdict compares with the claim."""
        return self.mean_x.estimate - self.mean_y.estimate


def compare(x: Sequence[float], y: Sequence[float], *, direction: int) -> Comparison:
    """Every statistic of one claim's row; the verdict uses the permutation test."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    p_perm = permutation_p(xs, ys)
    return Comparison(
        mean_x=mean_ci(xs), mean_y=mean_ci(ys), iqm_x=iqm_ci(xs), iqm_y=iqm_ci(ys),
        improvement=probability_of_improvement_ci(xs, ys), permutation_p=p_perm,
        welch_p=welch_p(xs, ys), direction=direction,
        verdict=verdict(direction, float(np.mean(xs) - np.mean(ys)), p_perm))


# ---- many tasks: Agarwal et al. (2021) over a suite, one stratum per environment ----
# `per_task` is a sequence of 1-D arrays, one per environment (its seeds' normalised scores).
# The stratified bootstrap resamples the seeds of each environment apart (scipy.stats.bootstrap
# with one sample per environment); rliable, which implements the same, fails to import with
# pandas 3 (its arch < 8 pin), so it is not a dependency.

def _pooled(statistic: Callable) -> Callable:
    """A statistic of the pooled runs, as scipy's multi-sample bootstrap calls it."""
    def pooled(*tasks: np.ndarray, axis: int = -1) -> np.ndarray:
        return statistic(np.concatenate(tasks, axis=-1), axis=-1)
    return pooled


def _tasks(per_task: Sequence[Sequence[float]]) -> tuple[np.ndarray, ...]:
    return tuple(np.asarray(t, dtype=float) for t in per_task)


def aggregate_iqm_ci(per_task: Sequence[Sequence[float]]) -> Interval:
    """IQM of all runs of all tasks, with its 95% stratified-bootstrap interval."""
    tasks = _tasks(per_task)
    return _bootstrap(tasks, _pooled(_iqm_last), float(iqm(np.concatenate(tasks))))


def aggregate_mean_ci(per_task: Sequence[Sequence[float]]) -> Interval:
    """Mean of all runs of all tasks, with its 95% stratified-bootstrap interval."""
    tasks = _tasks(per_task)
    return _bootstrap(tasks, _pooled(_mean), float(np.mean(np.concatenate(tasks))))


def aggregate_difference_ci(x: Sequence[Sequence[float]], y: Sequence[Sequence[float]]
                            ) -> Interval:
    """IQM of x's pooled runs minus IQM of y's, with its 95% stratified-bootstrap interval."""
    xs, ys = _tasks(x), _tasks(y)
    count = len(xs)

    def difference(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        return (_pooled(_iqm_last)(*samples[:count]) - _pooled(_iqm_last)(*samples[count:]))

    return _bootstrap((*xs, *ys), difference, float(difference(*xs, *ys)))


def aggregate_poi_ci(x: Sequence[Sequence[float]], y: Sequence[Sequence[float]]) -> Interval:
    """Probability of improvement of x over y averaged over tasks (Agarwal et al.'s P(X > Y)),
    with its 95% stratified-bootstrap interval (x's and y's runs of each task resampled)."""
    xs, ys = _tasks(x), _tasks(y)
    if len(xs) != len(ys):
        raise ValueError(f"x has {len(xs)} tasks and y {len(ys)}")
    count = len(xs)

    def poi(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        return np.mean([_poi(a, b) for a, b in zip(samples[:count], samples[count:],
                                                    strict=True)], axis=0)

    return _bootstrap((*xs, *ys), poi, float(poi(*xs, *ys)))


def stratified_permutation_p(x: Sequence[Sequence[float]], y: Sequence[Sequence[float]],
                             statistic: Callable = iqm) -> float:
    """Two-sided permutation p-value of statistic(x's pooled runs) − statistic(y's), the
    labels permuted within each task (scipy's permutation_test has no strata).

    p = (1 + #{|permuted| >= |observed|}) / (1 + N_RESAMPLES), seeded: the same each time.
    """
    xs, ys = _tasks(x), _tasks(y)
    observed = statistic(np.concatenate(xs)) - statistic(np.concatenate(ys))
    rng = np.random.default_rng(RNG_SEED)
    left, right = [], []
    for a, b in zip(xs, ys, strict=True):
        pooled = np.concatenate([a, b])
        order = np.argsort(rng.random((N_RESAMPLES, pooled.size)), axis=1)
        shuffled = pooled[order]
        left.append(shuffled[:, : a.size])
        right.append(shuffled[:, a.size:])
    permuted = (statistic(np.concatenate(left, axis=1), axis=1)
                - statistic(np.concatenate(right, axis=1), axis=1))
    if not np.isfinite(observed):
        return float("nan")
    extreme = np.sum(np.abs(permuted) >= np.abs(observed) - 1e-12)
    return float((1 + extreme) / (1 + N_RESAMPLES))


def performance_profile(per_task: Sequence[Sequence[float]], taus: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fraction of runs (all tasks pooled) whose score exceeds each τ, with the 95%
    stratified-bootstrap band: (fraction, low, high), each [len(taus)]."""
    tasks = _tasks(per_task)
    taus = np.asarray(taus, dtype=float)

    def profile(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        pooled = np.concatenate(samples, axis=-1)  # [..., runs]
        # [τ, ...]: scipy wants a vector statistic's own axis first.
        return np.moveaxis(np.mean(pooled[..., None, :] > taus[:, None], axis=-1), -1, 0)

    fraction = profile(*tasks)
    result = stats.bootstrap(tasks, profile, vectorized=True, method="percentile",
                             confidence_level=CONFIDENCE, n_resamples=N_RESAMPLES,
                             rng=np.random.default_rng(RNG_SEED))
    low, high = result.confidence_interval
    return fraction, np.asarray(low), np.asarray(high)


def first_crossing(curve: Sequence[float], level: float) -> int | None:
    """The first episode (1-based) at which a curve is >= level; None if it never is.

    The way one reads a figure: where the line first reaches the level. E.g.
    [-10, -3, -1, -4] with level -2 → 3.
    """
    reached = np.flatnonzero(np.asarray(curve, dtype=float) >= level)
    return int(reached[0]) + 1 if reached.size else None


def _crossing_of_mean(curves: np.ndarray, level: float) -> np.ndarray:
    """First crossing (1-based; episodes + 1 if never) of the seed mean of [..., seeds,
    episodes] curves: one value per leading index."""
    reached = np.mean(curves, axis=-2) >= level
    return np.where(reached.any(axis=-1), np.argmax(reached, axis=-1) + 1.0,
                    reached.shape[-1] + 1.0)


def crossing_ci(curves: np.ndarray, level: float) -> Interval:
    """First crossing of the mean over seeds of [seeds, episodes] curves (episodes + 1 if it
    never crosses), with a 95% percentile-bootstrap interval over seeds.

    SciPy resamples the seeds' indices, and each resample's curves are picked by them.
    Percentile, because the crossing is a step function of the resample (BCa's jackknife
    assumes a smooth statistic).
    """
    curves = np.asarray(curves, dtype=float)
    estimate = float(_crossing_of_mean(curves, level))
    if curves.shape[0] < 2:
        return Interval(estimate, estimate, estimate)

    def crossing(seeds: np.ndarray, axis: int) -> np.ndarray:  # seeds: [..., resampled seeds]
        return _crossing_of_mean(curves[np.moveaxis(seeds, axis, -1).astype(int)], level)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # every resample crossing at one episode: degenerate
        result = stats.bootstrap((np.arange(curves.shape[0]),), crossing, vectorized=True,
                                 method="percentile", confidence_level=CONFIDENCE,
                                 n_resamples=N_RESAMPLES, rng=np.random.default_rng(RNG_SEED))
    low, high = result.confidence_interval
    return Interval(estimate, *(float(b) if np.isfinite(b) else estimate for b in (low, high)))


def compare_crossings(x: np.ndarray, y: np.ndarray, level: float, *,
                      direction: int) -> Comparison:
    """The row of a crossing: where the seed-mean curves of two [seeds, episodes] groups (same
    episodes) first reach `level`, their intervals, and the permutation test of the gap."""
    mean_x, mean_y = crossing_ci(x, level), crossing_ci(y, level)
    p_perm = crossing_difference_p(x, y, level)
    return Comparison(mean_x=mean_x, mean_y=mean_y, iqm_x=None, iqm_y=None, improvement=None,
                      permutation_p=p_perm, welch_p=np.nan, direction=direction,
                      verdict=verdict(direction, mean_x.estimate - mean_y.estimate, p_perm))


def crossing_difference_p(x: np.ndarray, y: np.ndarray, level: float) -> float:
    """Two-sided permutation-test p of crossing(mean of x) − crossing(mean of y): the seeds of
    two [seeds, episodes] groups (same episodes) are shuffled between the groups (SciPy
    permutes the seeds' indices into the pooled curves)."""
    pooled = np.concatenate([np.asarray(x, float), np.asarray(y, float)])
    if np.ptp(pooled) == 0:
        return 1.0  # every permutation gives the same difference, 0

    def difference(a: np.ndarray, b: np.ndarray, axis: int) -> np.ndarray:
        picks = (np.moveaxis(i, axis, -1).astype(int) for i in (a, b))
        return np.subtract(*(_crossing_of_mean(pooled[i], level) for i in picks))

    indices = (np.arange(len(x)), len(x) + np.arange(len(y)))
    result = stats.permutation_test(indices, difference, vectorized=True,
                                    n_resamples=N_RESAMPLES, alternative="two-sided",
                                    rng=np.random.default_rng(RNG_SEED))
    return float(result.pvalue)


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


def rolling_episodes_to_threshold(returns_sequence: Sequence[float], threshold: float,
                                  window: int) -> int | None:
    """The first episode e (1-based, >= window) from which the mean of every later window of
    `window` consecutive returns (episodes e−window+1..e, and on) is >= threshold; None if never.

    E.g. window 2 over [-10, -1, -3, 0, -1] with threshold -2: window means (episodes 2..5)
    [-5.5, -2, -1.5, -0.5] are all >= -2 from episode 3 on → 3.
    """
    returns = np.asarray(returns_sequence, dtype=float)
    if returns.size < window:
        return None
    means = np.convolve(returns, np.ones(window) / window, mode="valid")
    reached = episodes_to_threshold(means, threshold)
    return None if reached is None else reached + window - 1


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


# ---- Propositions 1–2: the TD target's variance under two discounts ----

def td_target_variance(rewards: Sequence[float], next_values: Sequence[float], *,
                       gamma: float) -> float:
    """Var[r + γ·Z] over a batch, Z = max_a' Q̂(s', a') (population variance, as logged)."""
    r, z = np.asarray(rewards, dtype=float), np.asarray(next_values, dtype=float)
    return float(np.var(r + gamma * z))


def variance_grows_with_discount(rewards: Sequence[float], next_values: Sequence[float], *,
                                 gamma: float, gamma_short: float) -> bool:
    """Whether Var[r + γ'Z] <= Var[r + γZ] for γ' < γ, by the exact condition on the batch.

    Var[r + γZ] − Var[r + γ'Z] = (γ − γ')·((γ + γ')·Var Z + 2·Cov(r, Z)), so the variance is
    no smaller under the larger discount iff Cov(r, Z) >= −(γ + γ')/2 · Var Z. Signs of r and Z
    (Propositions 1–2's hypotheses) do not decide it: a covariance that negative breaks it.
    """
    return covariance(rewards, next_values) >= covariance_bound(next_values, gamma=gamma,
                                                                gamma_short=gamma_short)


def covariance(rewards: Sequence[float], next_values: Sequence[float]) -> float:
    """Cov(r, Z) over a batch (population, like the variances)."""
    r, z = np.asarray(rewards, dtype=float), np.asarray(next_values, dtype=float)
    return float(np.mean((r - r.mean()) * (z - z.mean())))


def covariance_bound(next_values: Sequence[float], *, gamma: float, gamma_short: float) -> float:
    """−(γ + γ')/2 · Var Z: the least Cov(r, Z) at which the variance still grows with γ."""
    return -(gamma + gamma_short) / 2 * float(np.var(np.asarray(next_values, dtype=float)))


class Counterexample(NamedTuple):
    """A minibatch: the rewards r and next values Z = max_a' Q̂(s', a') of its transitions."""

    rewards: tuple[float, ...]
    next_values: tuple[float, ...]


PROPOSITION_COUNTEREXAMPLE = Counterexample(rewards=(1.0, 0.0), next_values=(0.0, 1.0))
"""Two transitions with r >= 0 and Z >= 0 (Proposition 1's hypotheses; negate both for
Proposition 2's) whose TD-target variance is larger under the smaller discount: Cov(r, Z) =
−1/4 < −(γ + γ')/2 · Var Z = −(γ + γ')/8 whenever γ + γ' < 2."""


# ---- paired designs: differences d(task, seed) = x(task, seed) − y(task, seed) ----
# The second study's statistic is D, the mean over tasks of each task's mean difference (each
# task weighs the same); its tests flip the signs of the pairs (results/study2/PLAN.md).

SIGN_FLIPS = 9999
Alternative = Literal["two-sided", "greater", "less"]


def paired_differences(x: Sequence[Sequence[float]], y: Sequence[Sequence[float]]
                       ) -> tuple[np.ndarray, ...]:
    """Per task, x − y seed by seed (the same seeds, in the same order, on both sides)."""
    xs, ys = _tasks(x), _tasks(y)
    if [a.shape for a in xs] != [b.shape for b in ys]:
        raise ValueError("x and y must have the same seeds on every task to be paired")
    return tuple(a - b for a, b in zip(xs, ys, strict=True))


def mean_of_task_means(per_task: Sequence[Sequence[float]], axis: int = -1) -> np.ndarray:
    """D: the mean over tasks of each task's mean (along `axis` of each task's array)."""
    return np.mean([np.mean(np.asarray(t, dtype=float), axis=axis) for t in per_task], axis=0)


def task_means_ci(per_task: Sequence[Sequence[float]], confidence: float = CONFIDENCE
                  ) -> Interval:
    """D with its stratified-bootstrap interval (seeds resampled within each task; for paired
    differences the pairs stay together)."""
    tasks = _tasks(per_task)

    def statistic(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        return mean_of_task_means(samples, axis=axis)

    return _bootstrap(tasks, statistic, float(mean_of_task_means(tasks)), confidence)


def leave_one_out(per_task: Sequence[Sequence[float]], confidence: float = CONFIDENCE
                  ) -> list[Interval]:
    """For each task, D over the other tasks (`task_means_ci`): how much D rests on that one
    task. With one task there is nothing left: its interval is all NaN."""
    nan = Interval(float("nan"), float("nan"), float("nan"))
    return [task_means_ci([t for j, t in enumerate(per_task) if j != i], confidence)
            if len(per_task) > 1 else nan for i in range(len(per_task))]


def _all_signs(size: int) -> np.ndarray:
    """Every vector of ±1 of this size, [2**size, size]."""
    bits = (np.arange(2**size)[:, None] >> np.arange(size)) & 1
    return 1.0 - 2.0 * bits


def sign_flip_p(d: Sequence[Sequence[float]], *, shift: float = 0.0,
                alternative: Alternative = "two-sided") -> float:
    """Sign-flip permutation p-value of D of the paired differences d + shift, against a null
    symmetric about 0. Exact when the pairs are few (2**pairs <= SIGN_FLIPS: every sign vector,
    p = #{as extreme as observed} / 2**pairs); otherwise SIGN_FLIPS random flips (seeded), p =
    (1 + #{as extreme}) / (1 + SIGN_FLIPS)."""
    tasks = [np.asarray(t, dtype=float) + shift for t in d]
    observed = float(mean_of_task_means(tasks))
    sizes = [t.size for t in tasks]
    exact = 2 ** sum(sizes) <= SIGN_FLIPS
    if exact:
        signs = np.split(_all_signs(sum(sizes)), np.cumsum(sizes)[:-1], axis=1)
    else:
        rng = np.random.default_rng(RNG_SEED)
        signs = [rng.choice([-1.0, 1.0], size=(SIGN_FLIPS, n)) for n in sizes]
    draws = mean_of_task_means([t * s for t, s in zip(tasks, signs, strict=True)], axis=1)
    tolerance = 1e-12
    if alternative == "two-sided":
        extreme = np.sum(np.abs(draws) >= abs(observed) - tolerance)
    elif alternative == "greater":
        extreme = np.sum(draws >= observed - tolerance)
    else:
        extreme = np.sum(draws <= observed + tolerance)
    return float(extreme / draws.size) if exact else float((1 + extreme) / (1 + SIGN_FLIPS))


def tost_p(d: Sequence[Sequence[float]], margin: float) -> float:
    """Two one-sided tests of equivalence, |D| < margin: the larger of the p-values of
    "D > −margin" (flips of d + margin) and "D < +margin" (flips of d − margin)."""
    return max(sign_flip_p(d, shift=margin, alternative="greater"),
               sign_flip_p(d, shift=-margin, alternative="less"))


def minimum_detectable_difference(variances: Sequence[float], seeds: int, *, alpha: float,
                                  power: float = 0.8) -> float:
    """The smallest D a two-sided test at level `alpha` finds with probability `power`, for
    unpaired runs of `seeds` seeds per task with these per-task score variances (one per task,
    the same for both agents): (z_{1−α/2} + z_power) · √(Σ 2σ² / N) / T."""
    variances = np.asarray(variances, dtype=float)
    z = stats.norm.ppf(1 - alpha / 2) + stats.norm.ppf(power)
    return float(z * np.sqrt(np.sum(2 * variances) / seeds) / variances.size)


def seeds_for(variances: Sequence[float], target: float, *, alpha: float, low: int, high: int,
              power: float = 0.8) -> int:
    """The smallest N in [low, high] whose minimum detectable difference is <= target (high if
    none is)."""
    for seeds in range(low, high + 1):
        if minimum_detectable_difference(variances, seeds, alpha=alpha, power=power) <= target:
            return seeds
    return high
