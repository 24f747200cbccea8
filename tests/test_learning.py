"""Learning: DQN and NPV-DQN bring the gridworld's greedy return within 5% of its optimum.

The grid here is the paper's 7x7 patrol with 4 goals (one lap) instead of 20. With 20 goals
and γ = 0.99, hovering next to the first goal is worth more than patrolling (see
`discounted_optimal_return`), so a correct γ = 0.99 learner *should* not reach the undiscounted
optimum there; with one lap, patrolling is also the γ = 0.99 optimum, so reaching
`optimal_return` is the test of learning. Settings: lr 1e-3 and ε decaying over the first 30%,
to learn within 40,000 steps; everything else is the paper's.
"""

from __future__ import annotations

import numpy as np
import pytest

import npvdqn
from npvdqn.envs import PatrolGridParams, discounted_optimal_return, optimal_return

GRID = dict(env="gridworld", grid_goals=4, seeds=3, steps=40_000, lr=1e-3,
            exploration_fraction=0.3, eval_every=10_000, eval_episodes=1)


def test_one_lap_patrol_is_also_the_discounted_optimum():
    params = PatrolGridParams(num_goals=4)
    assert discounted_optimal_return(0.99, params) == pytest.approx(optimal_return(params))


@pytest.mark.parametrize("algo", ["dqn", "npv"])
def test_learns_the_gridworld_to_within_5_percent_of_the_optimum(algo):
    best = optimal_return(PatrolGridParams(num_goals=4))  # -56.08: -11.08 first leg, 3 x -15
    result = npvdqn.train(npvdqn.Config(algo=algo, **GRID))
    final = result.evals[result.evals["step"] == GRID["steps"]].groupby("seed")["return"].mean()
    assert len(final) == 3
    assert (final.to_numpy() >= best - 0.05 * abs(best)).all(), final.to_dict()
    # Training started far from it: the first evaluation is at least ten times worse.
    first = result.evals[result.evals["step"] == GRID["eval_every"]]["return"].to_numpy()
    assert np.mean(first) < 10 * best
