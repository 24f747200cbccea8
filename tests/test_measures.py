"""Measures of finished runs on hand-made episode tables and training logs."""

import numpy as np
import pandas as pd
import pytest

import npvdqn
from npvdqn.analysis import measures


def episodes(returns_by_seed: dict[int, list[float]]) -> pd.DataFrame:
    """An episodes table as a run writes it: 10-step episodes, none terminated."""
    rows = [(seed, i + 1, 10 * (i + 1), float(ret), 10, False, 0.0)
            for seed, returns in returns_by_seed.items() for i, ret in enumerate(returns)]
    return pd.DataFrame(rows, columns=["seed", "episode", "step", "return", "length",
                                       "terminated", "short_frac"])


TABLE = episodes({0: [-10, -1, -3, 0, -1], 1: [-10, -10, -10]})


def test_episodes_to_level_by_hand():
    # level -2. Seed 0 is below at episodes 1 and 3 → 4; seed 1 never → 3 + 1, censored.
    values, censored = measures.episodes_to_level(TABLE, -2.0)
    np.testing.assert_array_equal(values, [4.0, 4.0])
    assert censored == 1
    # 2-episode means: seed 0's (-5.5, -2, -1.5, -0.5) at episodes 2..5 hold from 3; seed 1's
    # (-10, -10) never → 4, censored.
    values, censored = measures.episodes_to_level(TABLE, -2.0, window=2)
    np.testing.assert_array_equal(values, [3.0, 4.0])
    assert censored == 1


def test_per_seed_windows_by_hand():
    np.testing.assert_allclose(measures.mean_window(TABLE, 1, 2), [-5.5, -10.0])
    np.testing.assert_allclose(measures.return_at(TABLE, 3), [-3.0, -10.0])
    np.testing.assert_allclose(measures.mean_after(TABLE, 3), [-0.5, np.nan])
    assert (measures.fewest_episodes(TABLE), measures.most_episodes(TABLE)) == (3, 5)
    np.testing.assert_array_equal(measures.return_curves(TABLE, 2), [[-10, -1], [-10, -10]])


def test_identical_runs_by_hand():
    same = TABLE.assign(short_frac=0.5)  # the selector's share is not part of the episodes
    other = TABLE.copy()
    other.loc[4, "return"] = -2.0
    assert measures.identical_episodes(TABLE, same)
    assert not measures.identical_episodes(TABLE, other)
    assert measures.identical_pairs({"dqn": TABLE, "npv": same, "x": other}) == [("dqn", "npv")]


def test_final_state_lines_of_the_paper_grid():
    # docs/decisions.md: random −5072.13, γ=0.99-optimal −1006.08, optimum −296.08.
    config = npvdqn.Config(env="gridworld", algo="dqn")
    plateau = measures.final_state_line(config, "plateau", 0.95)
    assert plateau.target_return == pytest.approx(-1006.08, abs=0.01)
    # −5072.13 + 0.95·(−1006.08 + 5072.13) = −1209.39
    assert plateau.level == pytest.approx(-1209.39, abs=0.01)
    # −5072.13 + 0.95·(−296.08 + 5072.13) = −534.88
    assert measures.final_state_line(config, "optimum", 0.95).level == pytest.approx(
        -534.88, abs=0.01)


def train_log(points: list[tuple[int, int, int, float, float]]) -> pd.DataFrame:
    return pd.DataFrame(points, columns=["seed", "step", "updates", "target_var_long",
                                         "target_var_short_sameq"])


def test_violations_where_and_after_how_many_updates():
    # Seed 0 fails at its first bin (1 update, 2.0 against 1.0: +100%); seed 1 at its second
    # (1 + 1000 updates so far, 1.5 against 1.0: +50%). Run b repeats seed 0's first point.
    a = train_log([(0, 1000, 1, 1.0, 2.0), (0, 2000, 1000, 1.0, 0.5),
                   (1, 1000, 1, 2.0, 1.0), (1, 2000, 1000, 1.0, 1.5), (1, 3000, 0, np.nan, 9.0)])
    b = train_log([(0, 1000, 1, 1.0, 2.0), (0, 2000, 1000, 1.0, 1.0)])
    found = measures.violations({"a": a, "b": b}, "target_var_short_sameq")
    assert found[["run", "seed", "step", "updates"]].values.tolist() == [
        ["a", 0, 1000, 1], ["a", 1, 2000, 1001], ["b", 0, 1000, 1]]
    np.testing.assert_allclose(found["excess"], [1.0, 0.5, 1.0])
    assert measures.distinct_events(found) == 2
    assert measures.updates_before_holding(found) == 1001
    none = measures.violations({"b": b.iloc[1:]}, "target_var_short_sameq")
    assert len(none) == 0 and measures.updates_before_holding(none) == 0
    assert len(measures.violations({"a": a}, "target_var_short")) == 0  # a DQN log: no Q'
