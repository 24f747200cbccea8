"""gymnax environments compiled through the adapter (envs/gymnax_adapter.py), and JAX envs
registered by name: termination against truncation, refusals, and learning Catch to a stated
threshold. The gymnax tests skip only where gymnax is not installed at all; an installed gymnax
that fails to import fails them (tests/conftest.py).
"""

from __future__ import annotations

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import requires

import npvdqn
from npvdqn.config import Config, ConfigError
from npvdqn.envs import CartPole, register_jax_env
from npvdqn.runners import env_for

if importlib.util.find_spec("gymnax") is not None:
    import gymnax

needs_gymnax = requires("gymnax", "gymnax")

TINY = dict(seeds=2, steps=40, eval_every=20, eval_episodes=2, learning_starts=8, batch_size=8,
            buffer_size=64, target_update_every=10)

def _acrobot():
    env, params = env_for(Config(env="gymnax:Acrobot-v1"))
    raw_env, raw_params = gymnax.make("Acrobot-v1")
    return env, params, raw_env, raw_params


@needs_gymnax
def test_gymnax_step_is_step_env_with_done_split_and_no_reset():
    env, params, raw_env, raw_params = _acrobot()
    assert (env.num_actions(params), env.observation_shape(params), params.max_steps) == (
        3, (6,), 500)
    _, state = env.reset(jax.random.key(0), params)
    key = jax.random.key(1)
    obs, next_state, reward, terminated, truncated = env.step(key, state, 2, params)
    raw_obs, raw_state, raw_reward, raw_done, _ = raw_env.step_env(key, state, 2, raw_params)
    np.testing.assert_array_equal(obs, raw_obs.astype(np.float32))
    assert obs.dtype == jnp.float32 and reward == raw_reward == -1.0
    assert not terminated and not truncated and not raw_done
    assert next_state.time == 1


@needs_gymnax
def test_gymnax_time_limit_is_a_truncation_and_the_goal_a_termination():
    env, params, raw_env, raw_params = _acrobot()
    _, state = env.reset(jax.random.key(0), params)
    key = jax.random.key(1)
    # At the step limit, hanging down (-cos a1 - cos(a1 + a2) = -2 < 1): gymnax's done is
    # only the limit, so a truncation; the state is not reset (time reaches 500).
    last = state.replace(time=499)
    _, after, _, terminated, truncated = env.step(key, last, 1, params)
    assert raw_env.step_env(key, last, 1, raw_params)[3]
    assert (bool(terminated), bool(truncated), int(after.time)) == (False, True, 500)
    # Swung up (a1 = pi, a2 = 0: -cos a1 - cos(a1 + a2) = 2 > 1): a termination, at the limit
    # too (the terminal condition wins), with reward 0 as gymnax gives it.
    for time in (10, 499):
        up = state.replace(joint_angle1=jnp.float32(np.pi), joint_angle2=jnp.float32(0.0),
                           velocity_1=jnp.float32(0.0), velocity_2=jnp.float32(0.0),
                           time=time)
        _, _, reward, terminated, truncated = env.step(key, up, 1, params)
        assert (bool(terminated), bool(truncated), float(reward)) == (True, False, 0.0)


@needs_gymnax
def test_gymnax_cartpole_terminates_like_gymnax():
    env, params = env_for(Config(env="gymnax:CartPole-v1"))
    _, state = env.reset(jax.random.key(0), params)
    edge = state.replace(x=jnp.float32(2.399), x_dot=jnp.float32(1.0))
    _, _, reward, terminated, truncated = env.step(jax.random.key(1), edge, 1, params)
    assert (bool(terminated), bool(truncated), float(reward)) == (True, False, 1.0)


@needs_gymnax
@pytest.mark.parametrize("env, what", [("gymnax:Pendulum-v1", "action space is Box"),
                                       ("gymnax:DeepSea-bsuite(foo=1)", "takes no argument 'foo'"),
                                       ("gymnax:Catch-bsuite(rows=)", "bad argument"),
                                       ("gymnax:NoSuch-v0", "not a gymnax id")])
def test_gymnax_unsupported_envs_are_refused(env, what):
    with pytest.raises(ConfigError, match="env") as error:
        npvdqn.train(Config(env=env, **TINY))
    assert what in str(error.value)


def test_a_registered_jax_env_is_a_valid_env():
    register_jax_env("test-cartpole", lambda: (CartPole(), CartPole().default_params()))
    env, params = env_for(Config(env="test-cartpole"))
    assert isinstance(env, CartPole) and params.max_steps == 500
    # A Config checks the name's syntax only (a run folder of a user's env reads back
    # without it); the run refuses a name nobody registered, in one line.
    config = Config(env="not-registered", **TINY)
    with pytest.raises(ConfigError, match="not a registered JAX environment"):
        npvdqn.train(config)
    with pytest.raises(ConfigError, match="register_jax_env"):
        Config(env="no spaces allowed")




LEARN = dict(lr=1e-3, loss="huber", batch_size=64, target_update_every=250,
             learning_starts=1_000, exploration_fraction=0.2, eval_episodes=10)


@needs_gymnax
def test_learns_catch_compiled():
    """bsuite's Catch (gymnax, compiled): +1 for a caught ball, -1 for a missed one, so a random
    policy scores about -0.6. Threshold: every seed's mean greedy return > 0.8 (measured: 1.0,
    every evaluation of every seed)."""
    result = npvdqn.train(Config(env="gymnax:Catch-bsuite", seeds=3, steps=5_000,
                                 eval_every=2_500, **LEARN))
    assert min(result.summary["final_eval_return_per_seed"]) > 0.8, result.summary


@needs_gymnax
def test_gymnax_arguments_reach_the_constructor_and_images_are_flattened():
    # DiscountingChain's optimal chain is set by mapping_seed (the chain rewarded 1.1).
    env, params = env_for(Config(env="gymnax:DiscountingChain-bsuite(mapping_seed=2)"))
    _, state = env.reset(jax.random.key(0), params)
    assert env.env.mapping_seed == 2 and np.argmax(np.asarray(state.rewards)) == 2
    # MinAtar's 10×10×4 Breakout grid reaches the network as 400 inputs.
    env, params = env_for(Config(env="gymnax:Breakout-MinAtar"))
    obs, _ = env.reset(jax.random.key(0), params)
    assert env.observation_shape(params) == (400,) and obs.shape == (400,)
