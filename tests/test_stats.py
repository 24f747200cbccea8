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
