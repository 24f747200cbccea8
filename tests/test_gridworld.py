"""The patrol gridworld: moves, rewards, goal cycle and episode ends traced by hand, and its
reference returns checked against independent computations."""

import heapq
import importlib
import itertools
import math
import warnings

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import npvdqn.envs
from npvdqn.envs import (
    PatrolGrid,
    PatrolGridParams,
    PatrolGridState,
    make_env,
    optimal_return,
    random_policy_return,
)

ENV = PatrolGrid()
PARAMS = ENV.default_params()
UP, LEFT, DOWN, RIGHT = 0, 1, 2, 3
KEY = jax.random.key(0)


def _state(x, y, goal_index=0, goals_collected=0, time=0) -> PatrolGridState:
    return PatrolGridState(
        position=jnp.array([x, y], dtype=jnp.int32),
        goal_index=jnp.int32(goal_index),
        goals_collected=jnp.int32(goals_collected),
        time=jnp.int32(time),
    )


def _run(actions, params=PARAMS):
    """Steps from the reset state; returns the per-step (obs, state, reward, terminated,
    truncated) tuples."""
    _, state = ENV.reset(KEY, params)
    trace = []
    for action in actions:
        out = ENV.step(KEY, state, action, params)
        state = out[1]
        trace.append(out)
    return trace


def _episode_returns(params: PatrolGridParams, actions: jax.Array) -> np.ndarray:
    """Undiscounted returns of fixed action sequences [N, T], rewards after the episode's end
    dropped."""

    def one(sequence):
        _, state = ENV.reset(KEY, params)

        def body(carry, action):
            state, done = carry
            _, state, reward, terminated, truncated = ENV.step(KEY, state, action, params)
            return (state, done | terminated | truncated), jnp.where(done, 0.0, reward)

        _, rewards = jax.lax.scan(body, (state, jnp.bool_(False)), sequence)
        return rewards.sum()

    return np.asarray(jax.jit(jax.vmap(one))(actions), dtype=np.float64)


def test_reset_is_the_fixed_start():
    obs, state = ENV.reset(jax.random.key(123), PARAMS)
    # Agent (0, 0), goal (-3, 3), divided by 3.
    np.testing.assert_array_equal(obs, np.array([0.0, 0.0, -1.0, 1.0], dtype=np.float32))
    assert obs.dtype == jnp.float32
    other_obs, _ = ENV.reset(jax.random.key(7), PARAMS)
    np.testing.assert_array_equal(obs, other_obs)
    assert int(state.goal_index) == int(state.goals_collected) == int(state.time) == 0


@pytest.mark.parametrize(
    ("action", "position", "reward"),
    [
        # Goal (-3, 3). Up to (0, 1): -sqrt(3² + 2²) = -sqrt(13).
        (UP, (0, 1), -math.sqrt(13)),
        # Left to (-1, 0): -sqrt(2² + 3²) = -sqrt(13).
        (LEFT, (-1, 0), -math.sqrt(13)),
        # Down to (0, -1): -sqrt(3² + 4²) = -5.
        (DOWN, (0, -1), -5.0),
        # Right to (1, 0): -sqrt(4² + 3²) = -5.
        (RIGHT, (1, 0), -5.0),
    ],
)
def test_each_action_moves_one_cell_and_scores_the_distance(action, position, reward):
    obs, state, got_reward, terminated, truncated = ENV.step(KEY, _state(0, 0), action, PARAMS)
    assert tuple(np.asarray(state.position)) == position
    assert float(got_reward) == pytest.approx(reward, abs=1e-6)
    assert got_reward.dtype == jnp.float32
    np.testing.assert_allclose(obs, np.array([*position, -3, 3], dtype=np.float32) / 3)
    assert not bool(terminated)
    assert not bool(truncated)
    assert int(state.time) == 1


@pytest.mark.parametrize(
    ("start", "action", "reward"),
    [
        # Left at x = -3 stays at (-3, 0): -sqrt(0² + 3²) = -3.
        ((-3, 0), LEFT, -3.0),
        # Up at y = 3 stays at (0, 3): -sqrt(3² + 0²) = -3.
        ((0, 3), UP, -3.0),
        # Right at x = 3 stays at (3, 3): -sqrt(6² + 0²) = -6.
        ((3, 3), RIGHT, -6.0),
        # Down at y = -3 stays at (-3, -3): -sqrt(0² + 6²) = -6.
        ((-3, -3), DOWN, -6.0),
    ],
)
def test_a_move_into_the_border_stays_put(start, action, reward):
    _, state, got_reward, _, _ = ENV.step(KEY, _state(*start), action, PARAMS)
    assert tuple(np.asarray(state.position)) == start
    assert float(got_reward) == pytest.approx(reward)


@pytest.mark.parametrize(
    ("start", "goal_index", "action", "next_goal"),
    [
        ((-3, 2), 0, UP, (3, 3)),
        ((2, 3), 1, RIGHT, (3, -3)),
        ((3, -2), 2, DOWN, (-3, -3)),
        ((-2, -3), 3, LEFT, (-3, 3)),
    ],
)
def test_reaching_the_goal_scores_zero_and_moves_it_clockwise(start, goal_index, action, next_goal):
    obs, state, reward, terminated, _ = ENV.step(
        KEY, _state(*start, goal_index=goal_index), action, PARAMS
    )
    assert float(reward) == 0.0
    assert int(state.goal_index) == (goal_index + 1) % 4
    assert int(state.goals_collected) == 1
    np.testing.assert_allclose(obs[2:], np.array(next_goal, dtype=np.float32) / 3)
    assert not bool(terminated)


def test_a_hand_traced_patrol_through_all_four_corners():
    staircase = [UP, LEFT] * 3
    actions = staircase + [RIGHT] * 6 + [DOWN] * 6 + [LEFT] * 6 + [UP] * 6
    trace = _run(actions)
    rewards = np.array([float(out[2]) for out in trace])
    # Staircase to (-3, 3): sqrt(13), sqrt(8), sqrt(5), sqrt(2), 1, 0; then each side of the
    # square at distance 5, 4, 3, 2, 1, 0 from the next corner.
    first_leg = -np.sqrt([13.0, 8.0, 5.0, 2.0, 1.0, 0.0])
    side = -np.array([5.0, 4.0, 3.0, 2.0, 1.0, 0.0])
    np.testing.assert_allclose(rewards, np.concatenate([first_leg, side, side, side, side]))
    goals_seen = [tuple(np.asarray(out[0][2:]) * 3) for out in trace[5::6]]
    assert goals_seen == [(3, 3), (3, -3), (-3, -3), (-3, 3), (3, 3)]
    final_state = trace[-1][1]
    assert int(final_state.goals_collected) == 5
    assert int(final_state.goal_index) == 1
    assert int(final_state.time) == 30


def test_terminates_when_the_last_goal_is_collected_even_on_the_last_step():
    params = PatrolGridParams(half_width=1, num_goals=2, max_steps=4)
    trace = _run([UP, LEFT, RIGHT, RIGHT], params)
    # Goal (-1, 1): up to (0, 1) scores -1, left reaches it (0); goal (1, 1): right to (0, 1)
    # scores -1, right reaches it (0) and collects the second goal on step 4 = max_steps.
    assert [float(out[2]) for out in trace] == [-1.0, 0.0, -1.0, 0.0]
    assert [bool(out[3]) for out in trace] == [False, False, False, True]
    assert [bool(out[4]) for out in trace] == [False, False, False, False]


def test_truncates_at_max_steps():
    params = PatrolGridParams(half_width=1, num_goals=2, max_steps=3)
    trace = _run([DOWN, DOWN, DOWN], params)
    # (0, -1) is sqrt(1² + 2²) from (-1, 1); the second and third moves hit the border.
    np.testing.assert_allclose([float(out[2]) for out in trace], [-math.sqrt(5)] * 3, rtol=1e-6)
    assert [bool(out[3]) for out in trace] == [False, False, False]
    assert [bool(out[4]) for out in trace] == [False, False, True]


def test_jit_equals_eager_and_vmap_equals_a_loop():
    states = jax.tree.map(
        lambda *leaves: jnp.stack(leaves),
        _state(0, 0),
        _state(-3, 2),
        _state(3, 3, goal_index=1),
        _state(1, -2, goal_index=3, goals_collected=19, time=999),
    )
    actions = jnp.array([UP, UP, DOWN, LEFT])
    keys = jax.random.split(KEY, 4)
    batched = jax.jit(jax.vmap(lambda k, s, a: ENV.step(k, s, a, PARAMS)))(keys, states, actions)
    traced_params = jax.jit(jax.vmap(ENV.step, in_axes=(0, 0, 0, None)))(
        keys, states, actions, PARAMS
    )
    for i in range(4):
        state = jax.tree.map(lambda leaf, i=i: leaf[i], states)
        eager = ENV.step(keys[i], state, actions[i], PARAMS)
        for batch_leaf, traced_leaf, eager_leaf in zip(
            jax.tree.leaves(batched),
            jax.tree.leaves(traced_params),
            jax.tree.leaves(eager),
            strict=True,
        ):
            np.testing.assert_array_equal(batch_leaf[i], eager_leaf)
            np.testing.assert_array_equal(traced_leaf[i], eager_leaf)
    # The last state hits the step limit without collecting its 20th goal.
    assert not bool(batched[3][3]) and bool(batched[4][3])


@pytest.mark.parametrize(
    ("params", "expected"),
    [
        # (0, 0) to (-1, 1) in two moves: up scores -1, left reaches it.
        (PatrolGridParams(half_width=1, num_goals=1, max_steps=10), -1.0),
        # One move only: up or left, both sqrt(13) from (-3, 3).
        (PatrolGridParams(half_width=3, num_goals=1, max_steps=1), -math.sqrt(13)),
        # Goal one as above (-1), then one move towards (1, 1): (0, 1) scores -1; cut at 3 steps.
        (PatrolGridParams(half_width=1, num_goals=2, max_steps=3), -2.0),
        # The same with room for the fourth move, which reaches (1, 1) and terminates.
        (PatrolGridParams(half_width=1, num_goals=2, max_steps=100), -2.0),
    ],
)
def test_optimal_return_by_hand(params, expected):
    assert optimal_return(params) == pytest.approx(expected)


def _dijkstra_best_return(params: PatrolGridParams) -> tuple[float, int]:
    """Least total distance to collect every goal, ignoring the step limit; and its moves."""
    hw = params.half_width
    corners = [(-hw, hw), (hw, hw), (hw, -hw), (-hw, -hw)]
    moves = [(0, 1), (-1, 0), (0, -1), (1, 0)]
    frontier = [(0.0, 0, 0, 0, 0)]  # cost, moves, x, y, goals collected
    settled = set()
    while frontier:
        cost, steps, x, y, collected = heapq.heappop(frontier)
        if collected == params.num_goals:
            return -cost, steps
        if (x, y, collected) in settled:
            continue
        settled.add((x, y, collected))
        goal = corners[collected % 4]
        for dx, dy in moves:
            nx, ny = min(max(x + dx, -hw), hw), min(max(y + dy, -hw), hw)
            step_cost = math.hypot(nx - goal[0], ny - goal[1])
            heapq.heappush(
                frontier,
                (cost + step_cost, steps + 1, nx, ny, collected + ((nx, ny) == goal)),
            )
    raise AssertionError("goals unreachable")


def test_optimal_return_default_params_equals_dijkstra_and_the_hand_argument():
    best, steps = _dijkstra_best_return(PARAMS)
    # The best path takes 6 + 19 * 6 = 120 moves, well inside the 1,000-step limit, so the limit
    # does not bind and the shortest path is the optimum.
    assert steps == 120 <= PARAMS.max_steps
    # By hand: the staircase to (-3, 3) costs sqrt(13) + sqrt(8) + sqrt(5) + sqrt(2) + 1 = 11.0843,
    # then each of the 19 sides 5 + 4 + 3 + 2 + 1 = 15: -(11.0843 + 285) = -296.0843.
    by_hand = -(math.sqrt(13) + math.sqrt(8) + math.sqrt(5) + math.sqrt(2) + 1 + 19 * 15)
    assert best == pytest.approx(by_hand)
    assert optimal_return() == pytest.approx(by_hand)
    assert optimal_return(PARAMS) == optimal_return()


def test_reference_returns_equal_enumeration_of_every_action_sequence():
    # Six steps allow 4⁶ = 4,096 equally likely sequences: their best return is the optimum under
    # the step limit and their mean is the uniform-random policy's exact expected return.
    params = PatrolGridParams(half_width=1, num_goals=3, max_steps=6)
    sequences = jnp.array(list(itertools.product(range(4), repeat=6)), dtype=jnp.int32)
    returns = _episode_returns(params, sequences)
    assert optimal_return(params) == pytest.approx(returns.max(), abs=1e-5)
    assert random_policy_return(params) == pytest.approx(returns.mean(), abs=1e-5)


def test_random_policy_return_matches_monte_carlo():
    params = PatrolGridParams(half_width=2, num_goals=3, max_steps=40)
    actions = jax.random.randint(jax.random.key(11), (4000, params.max_steps), 0, 4)
    returns = _episode_returns(params, actions)
    standard_error = returns.std() / np.sqrt(len(returns))
    assert abs(random_policy_return(params) - returns.mean()) < 4 * standard_error
    assert random_policy_return(params) < optimal_return(params)


def test_default_reference_returns():
    random_return = random_policy_return()
    assert random_return < optimal_return() < 0
    # A random walk spends its 1,000 steps a few cells from the goal.
    assert -8000 < random_return < -2000


def test_reference_returns_reject_bad_params():
    with pytest.raises(ValueError, match="half_width"):
        optimal_return(PatrolGridParams(half_width=0))
    with pytest.raises(ValueError, match="max_steps"):
        random_policy_return(PatrolGridParams(max_steps=0))


def test_make_env():
    env, params = make_env("gridworld")
    assert isinstance(env, PatrolGrid)
    assert params == PatrolGridParams(half_width=3, num_goals=20, max_steps=1000)
    assert env.num_actions(params) == 4
    assert env.observation_shape(params) == (4,)
    with pytest.raises(ValueError, match="gridworld"):
        make_env("grid")


def test_registered_gymnasium_env_passes_the_checker():
    env = gymnasium.make("npvdqn/PatrolGrid-v0")
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space == gymnasium.spaces.Box(-1.0, 1.0, (4,), np.float32)
    assert env.action_space == gymnasium.spaces.Discrete(4)


def test_registered_gymnasium_env_forwards_params_and_ends_episodes():
    env = gymnasium.make("npvdqn/PatrolGrid-v0", half_width=1, num_goals=2, max_steps=4)
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, np.array([0.0, 0.0, -1.0, 1.0], dtype=np.float32))
    outcomes = [env.step(action)[1:4] for action in (UP, LEFT, RIGHT, RIGHT)]
    # The hand trace of test_terminates_when_the_last_goal_is_collected_even_on_the_last_step.
    assert outcomes == [
        (-1.0, False, False),
        (0.0, False, False),
        (-1.0, False, False),
        (0.0, True, False),
    ]
    assert all(isinstance(r, float) and isinstance(t, bool) for r, t, _ in outcomes)


def test_registration_is_not_repeated_on_reload():
    # Gymnasium warns when an id is registered twice; the guard must keep that from happening.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(npvdqn.envs)
    assert "npvdqn/PatrolGrid-v0" in gymnasium.registry
