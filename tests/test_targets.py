"""Tests of npvdqn.core.targets: every head's TD targets at once, on hand-worked numbers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn.core.targets import (
    bootstrap_values,
    double_q_targets,
    n_step_targets,
    one_step_targets,
    window_end_observations,
)

# Two heads (long first), two transitions, two actions.
GAMMAS = jnp.array([0.9, 0.5])
REWARD = jnp.array([1.0, 2.0])
TERMINATED = jnp.array([False, True])
Q_NEXT = jnp.array([[[1.0, 3.0], [5.0, 4.0]],  # head 0: transition 0, transition 1
                    [[2.0, 0.0], [6.0, 7.0]]])  # head 1


def test_one_step_targets_by_hand():
    y = one_step_targets(REWARD, TERMINATED, Q_NEXT, gammas=GAMMAS)
    np.testing.assert_allclose(y, [[3.7, 2.0],  # 1 + 0.9 * max(1, 3); terminated: r = 2
                                   [2.0, 2.0]],  # 1 + 0.5 * max(2, 0); terminated: r = 2
                               rtol=1e-6)


def test_one_step_terminal_target_ignores_values_that_are_not_finite():
    q_next = Q_NEXT.at[:, 1].set(jnp.nan)
    y = one_step_targets(REWARD, TERMINATED, q_next, gammas=GAMMAS)
    assert y[:, 1].tolist() == [2.0, 2.0]


def test_double_q_targets_by_hand():
    online = jnp.array([[[1.0, 0.0], [0.0, 9.0]],  # head 0 picks action 0 in transition 0
                        [[0.0, 1.0], [9.0, 0.0]]])  # head 1 picks action 1
    y = double_q_targets(REWARD, TERMINATED, Q_NEXT, online, gammas=GAMMAS)
    np.testing.assert_allclose(y, [[1.9, 2.0],  # 1 + 0.9 * Q̂₀(s', 0) = 1 + 0.9 * 1
                                   [1.0, 2.0]],  # 1 + 0.5 * Q̂₁(s', 1) = 1 + 0.5 * 0
                               rtol=1e-6)


def test_double_q_reduces_to_one_step_when_the_networks_agree():
    np.testing.assert_array_equal(double_q_targets(REWARD, TERMINATED, Q_NEXT, Q_NEXT,
                                                   gammas=GAMMAS),
                                  one_step_targets(REWARD, TERMINATED, Q_NEXT, gammas=GAMMAS))


# Three windows of n = 3 steps: a full one, one ended by a termination at step 1, one cut by a
# time limit at step 1.
REWARDS = jnp.array([[1.0, 1.0, 1.0], [1.0, 2.0, 4.0], [3.0, 5.0, 7.0]])
WINDOW_TERMINATED = jnp.array([[False, False, False], [False, True, False],
                               [False, False, False]])
WINDOW_TRUNCATED = jnp.array([[False, False, False], [False, False, False],
                              [False, True, False]])
N_STEP_GAMMAS = jnp.array([0.5, 0.25])
NEXT_VALUES = jnp.array([[10.0, 99.0, 8.0], [20.0, 99.0, 4.0]])  # [H, B]


def test_n_step_targets_by_hand():
    y = n_step_targets(REWARDS, WINDOW_TERMINATED, WINDOW_TRUNCATED, NEXT_VALUES,
                       gammas=N_STEP_GAMMAS)
    np.testing.assert_allclose(y, [
        # γ = 0.5: 1 + 0.5 + 0.25 + 0.125 * 10 = 3; 1 + 0.5 * 2 = 2 (no bootstrap);
        #          3 + 0.5 * 5 + 0.25 * 8 = 7.5 (the time limit bootstraps at step 1)
        [3.0, 2.0, 7.5],
        # γ = 0.25: 1 + 0.25 + 0.0625 + 0.015625 * 20 = 1.625; 1 + 0.25 * 2 = 1.5;
        #           3 + 0.25 * 5 + 0.0625 * 4 = 4.5
        [1.625, 1.5, 4.5],
    ], rtol=1e-6)


def test_n_step_targets_of_one_step_windows_are_one_step_targets():
    y = n_step_targets(REWARD[:, None], TERMINATED[:, None], jnp.zeros((2, 1), bool),
                       bootstrap_values(Q_NEXT), gammas=GAMMAS)
    np.testing.assert_allclose(y, one_step_targets(REWARD, TERMINATED, Q_NEXT, gammas=GAMMAS),
                               rtol=1e-6)


def test_bootstrap_values_by_hand():
    q_next = jnp.array([[[1.0, 5.0, 2.0], [4.0, 3.0, 9.0]]])  # [H=1, B=2, A=3]
    np.testing.assert_array_equal(bootstrap_values(q_next), [[5.0, 9.0]])  # max_a
    online = jnp.array([[[3.0, 0.0, 0.0], [0.0, 1.0, 1.0]]])
    # argmax online: 0, and 1 (a tie goes to the lowest index) -> Q̂ = 1 and 3
    np.testing.assert_array_equal(bootstrap_values(q_next, online), [[1.0, 3.0]])


def test_window_end_observations_by_hand():
    next_obs = jnp.array([[[10.0], [11.0], [12.0]], [[20.0], [21.0], [22.0]]])  # [B, n, D]
    terminated = jnp.array([[False, False, False], [False, True, False]])
    truncated = jnp.array([[False, False, False], [True, False, False]])
    # No end: the last step's next observation; else the first end's (the truncation at 0).
    np.testing.assert_array_equal(window_end_observations(next_obs, terminated, truncated),
                                  [[12.0], [20.0]])


@pytest.mark.parametrize("name", ["one_step", "double_q", "n_step"])
def test_targets_jitted_equal_eager(name):
    fn, args = {
        "one_step": (one_step_targets, (REWARD, TERMINATED, Q_NEXT)),
        "double_q": (double_q_targets, (REWARD, TERMINATED, Q_NEXT, Q_NEXT[::-1])),
        "n_step": (n_step_targets, (REWARDS, WINDOW_TERMINATED, WINDOW_TRUNCATED, NEXT_VALUES)),
    }[name]
    gammas = N_STEP_GAMMAS if name == "n_step" else GAMMAS
    eager = fn(*args, gammas=gammas)
    jitted = jax.jit(lambda *a: fn(*a, gammas=gammas))(*args)
    np.testing.assert_allclose(jitted, eager, rtol=1e-6)
