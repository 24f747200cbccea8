"""Statistics of the claims on synthetic data whose answer is known."""

import numpy as np
import pytest

from npvdqn.analysis import stats


def test_identical_groups_are_not_supported():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0])
    row = stats.compare(x, x.copy(), direction=1)
    assert row.permutation_p == pytest.approx(1.0)
    assert row.improvement.estimate == pytest.approx(0.5)
    assert row.verdict == "not supported"


def test_clear_shift_in_claimed_direction_is_supported():
    rng = np.random.default_rng(1)
    baseline = rng.normal(0.0, 1.0, 10)
    row = stats.compare(baseline + 5.0, baseline[::-1], direction=1)
    assert row.permutation_p < 0.01 and row.welch_p < 0.01
    assert row.verdict == "supported"
    # "fewer episodes" is direction -1: a clear drop supports it.
    assert stats.compare(baseline - 5.0, baseline, direction=-1).verdict == "supported"


def test_clear_shift_against_claim_is_contradicted():
    rng = np.random.default_rng(2)
    baseline = rng.normal(0.0, 1.0, 10)
    assert stats.compare(baseline - 5.0, baseline, direction=1).verdict == "contradicted"


def test_verdict_rules():
    assert stats.verdict(1, 2.0, 0.01) == "supported"
    assert stats.verdict(1, -2.0, 0.01) == "contradicted"
    assert stats.verdict(-1, -2.0, 0.01) == "supported"
    assert stats.verdict(1, 2.0, 0.05) == "not supported"  # p must be below alpha
    assert stats.verdict(1, 2.0, float("nan")) == "not supported"
    with pytest.raises(ValueError):
        stats.verdict(0, 1.0, 0.01)


def test_bootstrap_ci_of_mean_covers_known_mean():
    x = np.random.default_rng(3).normal(loc=4.0, scale=2.0, size=2000)
    interval = stats.mean_ci(x)
    assert interval.low < 4.0 < interval.high
    # standard error 2/sqrt(2000) ≈ 0.045: a 95% interval is about ±0.09 wide
    assert interval.high - interval.low < 0.3


def test_ci_is_deterministic_and_a_point_without_spread():
    x = [1.0, 3.0, 2.0, 8.0, 5.0]
    assert stats.mean_ci(x) == stats.mean_ci(x)
    assert stats.iqm_ci([2.0, 2.0, 2.0]) == (2.0, 2.0, 2.0)


def test_iqm_by_hand():
    # 8 values sorted 1..8: trim 2 from each end → mean(3, 4, 5, 6) = 4.5
    assert stats.iqm(np.array([8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0])) == pytest.approx(4.5)
    # an outlier at the top is trimmed away: [0, 1, 2, 100] → mean(1, 2) = 1.5
    assert stats.iqm(np.array([0.0, 1.0, 2.0, 100.0])) == pytest.approx(1.5)


def test_probability_of_improvement_by_hand():
    assert stats.probability_of_improvement([1, 2, 3], [0, 0, 0]) == pytest.approx(1.0)
    assert stats.probability_of_improvement([0, 0, 0], [1, 2, 3]) == pytest.approx(0.0)
    assert stats.probability_of_improvement([1, 2, 3], [1, 2, 3]) == pytest.approx(0.5)
    # pairs of [1, 3] vs [2]: 1<2 (0), 3>2 (1) → 1/2
    assert stats.probability_of_improvement([1, 3], [2]) == pytest.approx(0.5)
    # [2, 2] vs [2, 1]: (2,2) ½, (2,1) 1, twice → 3/4
    assert stats.probability_of_improvement([2, 2], [2, 1]) == pytest.approx(0.75)
    interval = stats.probability_of_improvement_ci([5, 6, 7, 8], [1, 2, 3, 4])
    assert interval.estimate == pytest.approx(1.0) and interval.high == pytest.approx(1.0)


def test_ratio_of_means():
    interval = stats.ratio_of_means_ci([3.0, 3.2, 2.8, 3.1, 2.9], [2.0, 2.1, 1.9, 2.0, 2.0])
    assert interval.estimate == pytest.approx(15.0 / 10.0)
    assert interval.low < 1.5 < interval.high


def test_episodes_to_threshold_by_hand():
    # below -2 at episodes 1, 2 and 4; from episode 5 on every return is >= -2
    assert stats.episodes_to_threshold([-10, -5, -1, -3, -1, -1], -2) == 5
    assert stats.episodes_to_threshold([-10, -5, -9], -2) is None
    assert stats.episodes_to_threshold([0, -1, -2], -2) == 1  # equal counts as reached
    assert stats.episodes_to_threshold([-1, -1, -1, -3], -2) is None  # dips at the last one
    assert stats.episodes_to_threshold([-3, -3, -1], -2) == 3


def test_censor_counts_never_reached_as_episodes_plus_one():
    values, censored = stats.censor([5, None, 1], [10, 40, 7])
    np.testing.assert_array_equal(values, [5.0, 41.0, 1.0])
    assert censored == 1


def test_threshold_between_random_and_optimum():
    # random -200, optimum -100: 95% of the way is -105
    assert stats.threshold(-200.0, -100.0, 0.95) == pytest.approx(-105.0)


def test_band_is_mean_with_bounds_around_it():
    curves = np.random.default_rng(4).normal(size=(10, 300))
    mean, low, high = stats.band(curves)
    np.testing.assert_allclose(mean, curves.mean(axis=0))
    assert np.all(low <= mean + 1e-12) and np.all(mean <= high + 1e-12)
    flat = stats.band(np.ones((3, 4)))
    np.testing.assert_allclose(flat, np.ones((3, 4)))


def test_verdict_of_a_measure_that_is_only_censoring_is_never_decided():
    # Every value an episode count: significant either way, it says nothing of the claim.
    assert stats.verdict(-1, 2.6, 0.03, only_censoring=True) == "not supported"
    assert stats.verdict(-1, -2.6, 0.001, only_censoring=True) == "not supported"
    assert stats.verdict(-1, 2.6, 0.03) == "contradicted"


def test_holm_by_hand():
    # sorted 0.01, 0.03, 0.04 times 3, 2, 1 → 0.03, 0.06, 0.04 → non-decreasing: 0.03, 0.06, 0.06
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    # capped at 1: 0.6·2 = 1.2 → 1, then max(1, 0.7) = 1
    np.testing.assert_allclose(stats.holm([0.6, 0.7]), [1.0, 1.0])
    # a NaN is out of the family: the other p is alone, times 1
    np.testing.assert_allclose(stats.holm([np.nan, 0.02]), [np.nan, 0.02])
    np.testing.assert_allclose(stats.holm([0.2]), [0.2])


def test_rolling_episodes_to_threshold_by_hand():
    # window means of episodes (1,2), (2,3), (3,4), (4,5): -5.5, -2, -1.5, -0.5 at episodes 2..5;
    # all >= -2 from episode 3 on
    assert stats.rolling_episodes_to_threshold([-10, -1, -3, 0, -1], -2, 2) == 3
    # window 1 is the plain reading
    returns = [-10, -5, -1, -3, -1, -1]
    assert stats.rolling_episodes_to_threshold(returns, -2, 1) == stats.episodes_to_threshold(
        returns, -2) == 5
    # one window, (-1 + -3) / 2 = -2, ending at episode 2 → 2; fewer episodes than the window,
    # or window means alternating -5, -5, -5 → None
    assert stats.rolling_episodes_to_threshold([-1, -3], -2, 2) == 2
    assert stats.rolling_episodes_to_threshold([-1], -2, 2) is None
    assert stats.rolling_episodes_to_threshold([-1, -9, -1, -9], -2, 2) is None


def test_first_crossing_by_hand():
    assert stats.first_crossing([-10, -3, -1, -4], -2) == 3  # later dips do not matter
    assert stats.first_crossing([-2, -9], -2) == 1  # equal counts
    assert stats.first_crossing([-10, -3], -2) is None


CURVES = np.array([[-10.0, -1.0, -1.0, -1.0],
                   [-10.0, -3.0, -1.0, -1.0],
                   [-10.0, -3.0, -3.0, -1.0]])


def test_crossing_of_the_seed_mean_with_its_interval_by_hand():
    # The mean curve is [-10, -7/3, -5/3, -1]: it first reaches -2 at episode 3. A resample
    # crosses at 2 when it draws seed 0 at least twice (P = 7/27), at 4 when it draws seed 2 at
    # least twice (P = 7/27): both far above 2.5%, so the 95% interval is [2, 4].
    assert stats.crossing_ci(CURVES, -2.0) == (3.0, 2.0, 4.0)
    # never crossing: episodes + 1; identical seeds: a point
    assert stats.crossing_ci(CURVES, 0.0) == (5.0, 5.0, 5.0)
    assert stats.crossing_ci(np.tile(CURVES[:1], (3, 1)), -2.0) == (2.0, 2.0, 2.0)


def test_crossing_difference_permutation_p_by_hand():
    # x: two seeds at 0 (cross at 1), y: two at -5 (never: 3). Of the 6 ways to split the four
    # seeds in two pairs, the 4 mixed ones give means of -2.5 in both (difference 0); only the
    # observed split and its mirror reach |difference| = 2: p = 2/6.
    x, y = np.zeros((2, 2)), np.full((2, 2), -5.0)
    assert stats.crossing_difference_p(x, y, -2.0) == pytest.approx(1 / 3)
    assert stats.crossing_difference_p(CURVES, CURVES.copy(), -2.0) == pytest.approx(1.0)
    row = stats.compare_crossings(x, y, -2.0, direction=-1)
    assert (row.mean_x.estimate, row.mean_y.estimate, row.difference) == (1.0, 3.0, -2.0)
    assert row.iqm_x is None and row.improvement is None
    assert row.verdict == "not supported"  # p = 1/3


def test_proposition_counterexample_by_hand():
    # r = (1, 0), Z = (0, 1), both >= 0. γ = 1: targets (1, 1), variance 0; γ' = 0.5: targets
    # (1, 0.5), variance 0.25² = 0.0625. Larger under the smaller discount.
    r, z = stats.PROPOSITION_COUNTEREXAMPLE
    assert stats.td_target_variance(r, z, gamma=1.0) == pytest.approx(0.0)
    assert stats.td_target_variance(r, z, gamma=0.5) == pytest.approx(0.0625)
    # The paper's discounts: targets (1, 0.99) and (1, 0.7): variances 0.005² and 0.15².
    assert stats.td_target_variance(r, z, gamma=0.99) == pytest.approx(2.5e-5)
    assert stats.td_target_variance(r, z, gamma=0.7) == pytest.approx(0.0225)
    # Cov(r, Z) = mean((½, −½)·(−½, ½)) = −¼ < −(0.99 + 0.7)/2 · ¼ = −0.21125
    assert stats.covariance(r, z) == pytest.approx(-0.25)
    assert stats.covariance_bound(z, gamma=0.99, gamma_short=0.7) == pytest.approx(-0.21125)
    assert not stats.variance_grows_with_discount(r, z, gamma=0.99, gamma_short=0.7)


def test_covariance_condition_is_exactly_the_variance_comparison():
    rng = np.random.default_rng(5)
    for trial in range(200):
        r = rng.normal(size=3) * rng.choice([0.1, 1.0, 10.0])
        z = rng.normal(size=3) + (0.0 if trial % 2 else 5.0)
        grows = (stats.td_target_variance(r, z, gamma=0.7)
                 <= stats.td_target_variance(r, z, gamma=0.99))
        assert stats.variance_grows_with_discount(r, z, gamma=0.99, gamma_short=0.7) == grows
    # Same signs and no covariance: it holds (Var Z scaled by γ² > γ'²).
    assert stats.variance_grows_with_discount([1.0, 1.0], [0.0, 2.0], gamma=0.99,
                                              gamma_short=0.7)


# ---- the paired statistics of the second study ----

def test_mean_of_task_means_weighs_tasks_equally():
    # task means 2 and 10: D = 6, not the pooled mean (1 + 2 + 3 + 10) / 4 = 4.
    assert stats.mean_of_task_means([[1.0, 2.0, 3.0], [10.0]]) == pytest.approx(6.0)


def test_sign_flip_p_exact_by_hand():
    """d = (1, 2, 3): D = 2; of the 8 sign vectors only (+,+,+) and (−,−,−) give |D*| >= 2,
    so p = 2/8; one-sided ("greater") only (+,+,+): 1/8."""
    assert stats.sign_flip_p([[1.0, 2.0, 3.0]]) == pytest.approx(0.25)
    assert stats.sign_flip_p([[1.0, 2.0, 3.0]], alternative="greater") == pytest.approx(0.125)
    assert stats.sign_flip_p([[1.0, 2.0, 3.0]], alternative="less") == pytest.approx(1.0)


def test_sign_flip_p_shift_and_no_difference():
    assert stats.sign_flip_p([[0.0, 0.0], [0.0]]) == 1.0
    # d + shift with shift 1 on d = (-1, -1, -1): all zero, p = 1.
    assert stats.sign_flip_p([[-1.0, -1.0, -1.0]], shift=1.0) == 1.0


def test_sign_flip_p_random_draws_when_pairs_are_many():
    d = [np.full(20, 0.1)]  # 2**20 > SIGN_FLIPS: random flips; all pairs the same sign
    p = stats.sign_flip_p(d)
    assert p == pytest.approx((1 + np.sum(np.abs(stats.mean_of_task_means(
        [np.full(20, 0.1) * np.random.default_rng(0).choice([-1.0, 1.0], (stats.SIGN_FLIPS, 20))],
        axis=1)) >= 0.1 - 1e-12)) / (1 + stats.SIGN_FLIPS))
    assert p < 0.001


def test_tost_equivalence_by_hand():
    """d = (0.01, -0.01, 0.02, 0.0, 0.01), δ = 0.05: d + δ are all positive, so "D > −δ" has
    exact p = 1/32 (only all +); d − δ all negative: "D < δ" p = 1/32. TOST p = 1/32."""
    d = [[0.01, -0.01, 0.02, 0.0, 0.01]]
    assert stats.tost_p(d, 0.05) == pytest.approx(1 / 32)
    # A clear difference is not equivalent: d = 0.2 everywhere, "D < δ" cannot be shown.
    assert stats.tost_p([[0.2] * 5], 0.05) == pytest.approx(1.0)


def test_minimum_detectable_difference_by_hand():
    """σ² = 0.04 on 4 tasks, N = 25: SE = √(4 · 2 · 0.04 / 25) / 4 = 0.0283; at α = 0.05 and
    power 0.8, z = 1.960 + 0.842 = 2.802: MDE = 0.0792."""
    mde = stats.minimum_detectable_difference([0.04] * 4, 25, alpha=0.05)
    assert mde == pytest.approx(2.8016 * np.sqrt(4 * 2 * 0.04 / 25) / 4, rel=1e-4)
    assert mde == pytest.approx(0.0792, abs=1e-4)
    # N for MDE <= 0.05: 2.8016² · 0.32 / (16 · 0.05²) = 62.8, so 63; capped by `high`.
    assert stats.seeds_for([0.04] * 4, 0.05, alpha=0.05, low=10, high=100) == 63
    assert stats.seeds_for([0.04] * 4, 0.05, alpha=0.05, low=10, high=40) == 40


def test_paired_differences_need_the_same_seeds():
    assert [list(t) for t in stats.paired_differences([[1.0, 2.0]], [[0.5, 3.0]])] == [[0.5, -1.0]]
    with pytest.raises(ValueError, match="same seeds"):
        stats.paired_differences([[1.0, 2.0]], [[1.0]])


def test_leave_one_out_is_d_over_the_other_tasks():
    # Task means 1, 2, 6: without task 0 D = (2 + 6) / 2 = 4, without 1: (1 + 6) / 2 = 3.5,
    # without 2: (1 + 2) / 2 = 1.5.
    d = [np.array([1.0, 1.0]), np.array([1.0, 3.0]), np.array([6.0, 6.0])]
    assert [i.estimate for i in stats.leave_one_out(d)] == [4.0, 3.5, 1.5]
    (alone,) = stats.leave_one_out([np.array([1.0, 2.0])])
    assert np.isnan(alone.estimate) and np.isnan(alone.low)
