"""Tests of PQN's maths (npvdqn.core.pqn) on hand-worked numbers: the λ-return with a
termination and a truncation for two discounts, its λ = 0 and λ = 1 ends, the loss."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn.core import pqn

# One environment, 5 steps: step 1 terminates, step 3 is cut by a time limit.
REWARD = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0])
TERMINATED = jnp.array([False, True, False, False, False])
TRUNCATED = jnp.array([False, False, False, True, False])
# max_a Q(s'_t, a) of the true next observations: at step 1 a terminal one (never read), at
# step 3 the final observation before the reset, at step 4 the one after the rollout's end.
MAX_Q = jnp.array([10.0, 20.0, 30.0, 40.0, 50.0])


@pytest.mark.parametrize("gamma, expected", [
    # γ = 0.9, λ = 0.5, backwards:
    # G₄ = 5 + 0.9·50 = 50 (the rollout's last step bootstraps);
    # G₃ = 4 + 0.9·40 = 40 (the truncation bootstraps from its final observation);
    # G₂ = 3 + 0.9·(0.5·30 + 0.5·G₃) = 3 + 0.9·35 = 34.5;
    # G₁ = 2 (the termination: no bootstrap);
    # G₀ = 1 + 0.9·(0.5·10 + 0.5·G₁) = 1 + 0.9·6 = 6.4.
    (0.9, [6.4, 2.0, 34.5, 40.0, 50.0]),
    # γ = 0.5: G₄ = 5 + 25 = 30; G₃ = 4 + 20 = 24; G₂ = 3 + 0.5·(15 + 12) = 16.5; G₁ = 2;
    # G₀ = 1 + 0.5·(5 + 1) = 4.
    (0.5, [4.0, 2.0, 16.5, 24.0, 30.0]),
])
def test_lambda_returns_by_hand_with_a_termination_and_a_truncation(gamma, expected):
    returns = pqn.lambda_returns(REWARD, TERMINATED, TRUNCATED, MAX_Q, gamma=gamma, lambda_=0.5)
    np.testing.assert_allclose(returns, expected, rtol=1e-6)
    jitted = jax.jit(pqn.lambda_returns)(REWARD, TERMINATED, TRUNCATED, MAX_Q, gamma=gamma,
                                         lambda_=0.5)
    np.testing.assert_allclose(jitted, expected, rtol=1e-6)


def test_lambda_zero_is_the_one_step_q_learning_target():
    # λ = 0: G_t = r_t + γ (1 − terminated_t) max Q(s'_t) = [1 + 9, 2, 3 + 27, 4 + 36, 5 + 45].
    returns = pqn.lambda_returns(REWARD, TERMINATED, TRUNCATED, MAX_Q, gamma=0.9, lambda_=0.0)
    np.testing.assert_allclose(returns, [10.0, 2.0, 30.0, 40.0, 50.0], rtol=1e-6)


def test_lambda_one_is_the_monte_carlo_return_where_the_episode_terminates():
    # λ = 1, an episode that terminates at its last step: the Q-values are never read.
    # G₂ = 3; G₁ = 2 + 0.9·3 = 4.7; G₀ = 1 + 0.9·4.7 = 5.23.
    returns = pqn.lambda_returns(jnp.array([1.0, 2.0, 3.0]), jnp.array([False, False, True]),
                                 jnp.zeros(3, bool), jnp.array([7.0, -8.0, 1e30]), gamma=0.9,
                                 lambda_=1.0)
    np.testing.assert_allclose(returns, [5.23, 4.7, 3.0], rtol=1e-6)


def test_squared_td_loss_by_hand():
    # ½ mean((1 − 0)², (1 − 3)²) = ½ · (1 + 4) / 2 = 1.25.
    assert float(pqn.squared_td_loss(jnp.array([1.0, 1.0]), jnp.array([0.0, 3.0]))) == 1.25
