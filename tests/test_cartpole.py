"""The JAX CartPole against Gymnasium's CartPole-v1, and its jit/vmap behaviour."""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from npvdqn.envs import CartPole, CartPoleParams, CartPoleState, GymnasiumEnv, make_env

ENV = CartPole()
PARAMS = ENV.default_params()
STEP = jax.jit(lambda key, state, action: ENV.step(key, state, action, PARAMS))
RESET = jax.jit(lambda key: ENV.reset(key, PARAMS))


def _state_values(state: CartPoleState) -> np.ndarray:
    return np.array([state.x, state.x_dot, state.theta, state.theta_dot], dtype=np.float64)


def _sync(gym_env, state: CartPoleState) -> None:
    # Gymnasium integrates in float64; restarting it from our float32 state each step keeps a
    # long comparison from drifting apart through rounding alone.
    gym_env.unwrapped.state = _state_values(state)
    gym_env._elapsed_steps = int(state.time)


def _balancing_action(state: CartPoleState) -> int:
    # Pushing towards where the pole is falling keeps it up long enough to reach the time limit.
    return int(state.theta + 0.5 * state.theta_dot > 0)


def test_default_params_are_gymnasium_cartpole_v1():
    gym_env = gymnasium.make("CartPole-v1")
    unwrapped = gym_env.unwrapped
    for name in (
        "gravity",
        "masscart",
        "masspole",
        "length",
        "force_mag",
        "tau",
        "theta_threshold_radians",
        "x_threshold",
    ):
        assert getattr(PARAMS, name) == getattr(unwrapped, name), name
    assert PARAMS.max_steps == gym_env.spec.max_episode_steps == 500


def test_matches_gymnasium_on_thousands_of_transitions():
    gym_env = gymnasium.make("CartPole-v1")
    gym_env.reset(seed=0)
    rng = np.random.default_rng(0)
    key = jax.random.key(0)
    counts = {"transitions": 0, "terminated": 0, "truncated": 0}
    for episode in range(60):
        key, reset_key = jax.random.split(key)
        _, state = RESET(reset_key)
        gym_env.reset()
        if episode % 3 == 0:
            # Start near the limit so that truncation is hit without 500-step episodes.
            state = state.replace(time=jnp.int32(480))
        balancing = episode % 2 == 0
        while True:
            action = _balancing_action(state) if balancing else int(rng.integers(2))
            _sync(gym_env, state)
            gym_obs, gym_reward, gym_terminated, gym_truncated, _ = gym_env.step(action)
            key, step_key = jax.random.split(key)
            obs, state, reward, terminated, truncated = STEP(step_key, state, action)

            np.testing.assert_allclose(np.asarray(obs), gym_obs, rtol=1e-4, atol=1e-5)
            assert obs.dtype == jnp.float32
            assert float(reward) == gym_reward
            assert bool(terminated) == gym_terminated
            assert bool(truncated) == gym_truncated
            counts["transitions"] += 1
            counts["terminated"] += gym_terminated
            counts["truncated"] += gym_truncated
            if gym_terminated or gym_truncated:
                break
    assert counts["transitions"] >= 2000
    assert counts["terminated"] >= 20
    assert counts["truncated"] >= 10


def test_termination_on_the_last_step_is_also_truncated_as_in_gymnasium():
    # theta just inside 12° = 0.20944 rad and spinning outwards: the 500th step terminates, and
    # Gymnasium's TimeLimit still reports truncated on it.
    state = CartPoleState(
        x=jnp.float32(0.0),
        x_dot=jnp.float32(0.0),
        theta=jnp.float32(0.2),
        theta_dot=jnp.float32(1.0),
        time=jnp.int32(499),
    )
    gym_env = gymnasium.make("CartPole-v1")
    gym_env.reset(seed=0)
    _sync(gym_env, state)
    _, gym_reward, gym_terminated, gym_truncated, _ = gym_env.step(1)
    _, _, reward, terminated, truncated = ENV.step(jax.random.key(0), state, 1, PARAMS)
    assert (gym_reward, gym_terminated, gym_truncated) == (1.0, True, True)
    assert (float(reward), bool(terminated), bool(truncated)) == (1.0, True, True)


@pytest.mark.parametrize(("x", "expected"), [(2.39, False), (2.41, True), (-2.41, True)])
def test_cart_position_threshold(x, expected):
    state = CartPoleState(
        x=jnp.float32(x),
        x_dot=jnp.float32(0.0),
        theta=jnp.float32(0.0),
        theta_dot=jnp.float32(0.0),
        time=jnp.int32(0),
    )
    _, next_state, _, terminated, truncated = ENV.step(jax.random.key(0), state, 0, PARAMS)
    # With x_dot = 0 the Euler step leaves x where it was.
    assert float(next_state.x) == pytest.approx(x)
    assert bool(terminated) == expected
    assert not bool(truncated)
    assert int(next_state.time) == 1


def test_reset_is_uniform_in_the_start_box_and_depends_on_the_key():
    obs, state = jax.vmap(lambda key: ENV.reset(key, PARAMS))(
        jax.random.split(jax.random.key(1), 1000)
    )
    assert obs.shape == (1000, 4)
    assert obs.dtype == jnp.float32
    assert np.all(np.abs(np.asarray(obs)) < 0.05)
    assert np.all(np.asarray(state.time) == 0)
    # 1000 uniform draws on (-0.05, 0.05) have a standard deviation near 0.1 / sqrt(12) = 0.0289.
    np.testing.assert_allclose(np.asarray(obs).std(axis=0), 0.0289, atol=0.003)
    obs_a, _ = RESET(jax.random.key(2))
    obs_b, _ = RESET(jax.random.key(3))
    obs_a_again, _ = RESET(jax.random.key(2))
    assert not np.allclose(obs_a, obs_b)
    np.testing.assert_array_equal(obs_a, obs_a_again)


def test_jit_equals_eager_and_vmap_equals_a_loop():
    keys = jax.random.split(jax.random.key(4), 8)
    actions = jnp.array([0, 1, 1, 0, 1, 0, 0, 1])
    _, states = jax.vmap(lambda key: ENV.reset(key, PARAMS))(keys)
    batched = jax.jit(jax.vmap(lambda key, state, action: ENV.step(key, state, action, PARAMS)))(
        keys, states, actions
    )
    for i in range(len(keys)):
        state = jax.tree.map(lambda leaf, i=i: leaf[i], states)
        eager = ENV.step(keys[i], state, actions[i], PARAMS)
        jitted = STEP(keys[i], state, actions[i])
        for batch_leaf, eager_leaf, jit_leaf in zip(
            jax.tree.leaves(batched), jax.tree.leaves(eager), jax.tree.leaves(jitted), strict=True
        ):
            np.testing.assert_allclose(batch_leaf[i], eager_leaf, rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose(jit_leaf, eager_leaf, rtol=1e-6, atol=1e-7)


def test_step_accepts_traced_params():
    _, state = ENV.reset(jax.random.key(5), PARAMS)
    step_traced = jax.jit(ENV.step)
    expected = ENV.step(jax.random.key(6), state, 1, PARAMS)
    got = step_traced(jax.random.key(6), state, 1, CartPoleParams())
    for got_leaf, expected_leaf in zip(
        jax.tree.leaves(got), jax.tree.leaves(expected), strict=True
    ):
        np.testing.assert_allclose(got_leaf, expected_leaf, rtol=1e-6, atol=1e-7)


# Gymnasium's own CartPole space is unbounded in the velocities, which the checker warns about.
@pytest.mark.filterwarnings("ignore:.*Box observation space m")
def test_make_env_and_gymnasium_wrapper():
    env, params = make_env("cartpole")
    assert isinstance(env, CartPole)
    assert params == CartPoleParams()
    assert env.num_actions(params) == 2
    assert env.observation_shape(params) == (4,)
    with pytest.raises(ValueError, match="cartpole"):
        make_env("pong")
    gym_space = gymnasium.make("CartPole-v1").observation_space
    wrapped = GymnasiumEnv(env, params, observation_space=gym_space)
    check_env(wrapped, skip_render_check=True)
    obs, _ = wrapped.reset(seed=7)
    assert obs.dtype == np.float32
    obs_again, _ = wrapped.reset(seed=7)
    np.testing.assert_array_equal(obs, obs_again)
