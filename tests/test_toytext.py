"""Gymnasium's toy-text MDPs compiled from their tables: the same MDP as Gymnasium's own env."""

import gymnasium
import jax
import numpy as np
import pytest

from npvdqn.config import Config, ConfigError
from npvdqn.envs.registry import make_jax_env
from npvdqn.envs.toytext import make_toytext_env, optimal_return


@pytest.mark.parametrize("env_id", ["CliffWalking-v1", "Taxi-v4"])
def test_deterministic_tables_step_as_gymnasium(env_id):
    """From the same state and action, the compiled env and Gymnasium's agree on the next
    state, reward and termination, over 300 random steps (both envs are deterministic)."""
    env, params = make_toytext_env(env_id)
    reference = gymnasium.make(env_id).unwrapped
    reference.reset(seed=0)
    rng = np.random.default_rng(0)
    _, state = env.reset(jax.random.key(0), params)
    reference.s = int(state.state)
    for t in range(300):
        action = int(rng.integers(env.num_actions(params)))
        obs, state, reward, terminated, _ = env.step(jax.random.key(t), state, action, params)
        ref_obs, ref_reward, ref_terminated, _, _ = reference.step(action)
        assert int(state.state) == int(ref_obs) and int(np.argmax(obs)) == int(ref_obs)
        assert float(reward) == ref_reward and bool(terminated) == ref_terminated
        if ref_terminated:
            _, state = env.reset(jax.random.key(1000 + t), params)
            reference.s = int(state.state)


def test_slippery_frozenlake_draws_the_tables_probabilities():
    """FrozenLake's slippery move from the start, action 2 (right): 1/3 each to down (4),
    stay (0) and right (1); 3,000 draws land within 0.03 of 1/3 each."""
    env, params = make_toytext_env("FrozenLake-v1")
    _, state = env.reset(jax.random.key(0), params)
    assert int(state.state) == 0  # FrozenLake always starts at the top-left corner
    keys = jax.random.split(jax.random.key(1), 3000)
    step = jax.vmap(lambda k: env.step(k, state, 2, params)[1].state)
    counts = np.bincount(np.asarray(step(keys)), minlength=16) / 3000
    np.testing.assert_allclose(counts[[0, 1, 4]], [1 / 3] * 3, atol=0.03)
    assert counts.sum() == pytest.approx(1.0) and counts[[0, 1, 4]].sum() == pytest.approx(1.0)


def test_time_limit_is_a_truncation():
    env, params = make_toytext_env("CliffWalking-v1")  # Gymnasium sets no limit: 200 here
    _, state = env.reset(jax.random.key(0), params)
    assert params.max_steps == 200
    for t in range(200):  # action 0 (up) from the start: the agent walks into the top wall
        _, state, _, terminated, truncated = env.step(jax.random.key(t), state, 0, params)
    assert not bool(terminated) and bool(truncated)
    assert make_toytext_env("Taxi-v4")[1].max_steps == 200
    assert make_toytext_env("FrozenLake-v1")[1].max_steps == 100


def test_optimal_returns_by_hand():
    # CliffWalking: up, 11 moves right, down: 13 steps at -1 each.
    assert optimal_return("CliffWalking-v1") == -13.0
    # FrozenLake 4x4 without slipping: the goal is always reached (reward 1 once).
    assert optimal_return("FrozenLake-v1(is_slippery=false)") == pytest.approx(1.0)
    # Slippery: the goal is reached with probability below 1, above a half.
    assert 0.5 < optimal_return("FrozenLake-v1") < 1.0


def test_names_and_refusals():
    env, _ = make_jax_env("toytext:FrozenLake-v1(is_slippery=false)")
    assert env.observation_shape(None) == (16,)
    Config(env="toytext:Taxi-v4")  # a valid name
    with pytest.raises(ConfigError, match="not a toy-text env"):
        make_jax_env("toytext:CartPole-v1")
    with pytest.raises(ConfigError, match="gymnasium.make failed"):
        make_jax_env("toytext:NoSuchEnv-v0")
