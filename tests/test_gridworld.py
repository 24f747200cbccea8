"""The patrol gridworld: moves, rewards, goal cycle and episode ends traced by hand, and its
reference returns checked against independent computations."""

import heapq
import importlib
import itertools
import math
import time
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
    discounted_optimal_return,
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


# The start-to-hover path of a discounted learner (default params): the staircase towards (-3, 3)
# with ties to the lower action index, then up into the border next to the goal, forever.
# Rewards: (0, 1) sqrt(13), (-1, 1) sqrt(8), (-1, 2) sqrt(5), (-2, 2) sqrt(2), (-2, 3) 1, then
# 995 bumps at (-2, 3), 1 each: -(sqrt(13) + sqrt(8) + sqrt(5) + sqrt(2)) - 1 * (1000 - 4)
# = -(3.60555 + 2.82843 + 2.23607 + 1.41421) - 996 = -10.08426 - 996 = -1006.08426.
_HOVER_ACTIONS = [UP, LEFT, UP, LEFT, UP] + [UP] * 995
_HOVER_RETURN = -(math.sqrt(13) + math.sqrt(8) + math.sqrt(5) + math.sqrt(2)) - 996


def _patrol_break_even_discount() -> float:
    """The discount at which hovering next to the first goal and collecting it are worth the same.

    Hovering at (-2, 3) is worth -1 / (1 - g). Collecting scores 0 and leaves 19 sides of the
    square, each scoring 5, 4, 3, 2, 1, 0 over 6 moves, the last one terminal: worth
    g * -(5 + 4g + 3g² + 2g³ + g⁴) * (1 - g^114) / (1 - g^6). Bisection on the difference.
    """

    def collect_minus_hover(g):
        side = 5 + 4 * g + 3 * g**2 + 2 * g**3 + g**4
        return -g * side * (1 - g**114) / (1 - g**6) + 1 / (1 - g)

    lo, hi = 0.99, 0.9999
    assert collect_minus_hover(lo) < 0 < collect_minus_hover(hi)
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if collect_minus_hover(mid) < 0 else (lo, mid)
    return (lo + hi) / 2


def _value_iteration_return(params: PatrolGridParams, gamma: float, sweeps: int) -> float:
    """Independent check: plain Q value iteration over (x, y, goals collected) built by loops,
    greedy rollout with ties to the lowest action index."""
    hw, goals = params.half_width, params.num_goals
    corners = [(-hw, hw), (hw, hw), (hw, -hw), (-hw, -hw)]
    moves = [(0, 1), (-1, 0), (0, -1), (1, 0)]
    cells = [(x, y) for x in range(-hw, hw + 1) for y in range(-hw, hw + 1)]
    states = [(x, y, c) for c in range(goals) for x, y in cells]
    index = {state: i for i, state in enumerate(states)}
    terminal = len(states)
    reward = np.zeros((terminal, 4))
    successor = np.zeros((terminal, 4), dtype=int)
    for (x, y, c), i in index.items():
        gx, gy = corners[c % 4]
        for a, (dx, dy) in enumerate(moves):
            nx, ny = min(max(x + dx, -hw), hw), min(max(y + dy, -hw), hw)
            reward[i, a] = -math.hypot(nx - gx, ny - gy)
            nc = c + ((nx, ny) == (gx, gy))
            successor[i, a] = terminal if nc == goals else index[(nx, ny, nc)]
    value = np.zeros(terminal + 1)
    for _ in range(sweeps):
        q = reward + gamma * value[successor]
        value[:terminal] = q.max(axis=1)
    q = reward + gamma * value[successor]
    state, total = index[(0, 0, 0)], 0.0
    for _ in range(params.max_steps):
        action = int(np.argmax(q[state] >= q[state].max() - 1e-9))
        total += reward[state, action]
        state = successor[state, action]
        if state == terminal:
            break
    return total


def test_discounted_optimal_return_near_one_is_the_undiscounted_optimum():
    # -(sqrt(13) + sqrt(8) + sqrt(5) + sqrt(2) + 1 + 19 * 15) = -296.0843.
    for gamma in (0.997, 0.999, 0.9999):
        assert discounted_optimal_return(gamma) == pytest.approx(optimal_return(), abs=1e-9)
    assert discounted_optimal_return(0.9999) == pytest.approx(-296.08425994008, abs=1e-9)


def test_discounted_optimal_return_at_0_99_hovers_next_to_the_first_goal():
    got = discounted_optimal_return(0.99)
    assert got == pytest.approx(_HOVER_RETURN, abs=1e-9)
    assert got == pytest.approx(-1006.08426, abs=1e-5)
    # The hand-traced hovering path really scores that in the environment itself (float32).
    hover = _episode_returns(PARAMS, jnp.array([_HOVER_ACTIONS], dtype=jnp.int32))[0]
    assert hover == pytest.approx(_HOVER_RETURN, abs=1e-3)
    # Why: at (-2, 3) hovering is worth -1 / (1 - 0.99) = -100, collecting and patrolling
    # 0.99 * -(5 + 4g + 3g² + 2g³ + g⁴) (1 - g^114) / (1 - g^6) = -170.78 (see the break-even
    # helper); the discounted learner's optimum is 710 points worse than the undiscounted one:
    # 996 hover steps cost 996 where patrolling the rest costs 1 + 19 * 15 = 286.
    assert optimal_return() - got == pytest.approx(996 - 1 - 285, abs=1e-9)
    assert discounted_optimal_return(0.999) >= got


def test_discounted_optimal_return_switches_at_the_hand_computed_break_even():
    break_even = _patrol_break_even_discount()
    assert break_even == pytest.approx(0.995533, abs=1e-6)
    assert discounted_optimal_return(break_even - 1e-6) == pytest.approx(_HOVER_RETURN, abs=1e-9)
    assert discounted_optimal_return(break_even + 1e-6) == pytest.approx(optimal_return(), abs=1e-9)
    # Every discount below the break-even hovers (0 is myopic: greedily reaches each goal).
    for gamma in (0.5, 0.7, 0.8, 0.9, 0.95, 0.995):
        assert discounted_optimal_return(gamma) == pytest.approx(_HOVER_RETURN, abs=1e-9)
    assert discounted_optimal_return(0.0) == pytest.approx(optimal_return(), abs=1e-9)
    assert discounted_optimal_return(0.996) == pytest.approx(optimal_return(), abs=1e-9)


@pytest.mark.parametrize("gamma", [0.1, 0.5, 0.9, 0.99, 0.999])
def test_discounted_optimal_return_goes_straight_to_a_single_goal(gamma):
    # With one goal, collecting it is terminal (value 0), which beats any hovering
    # (-1 / (1 - gamma)): up to (0, 1) scores -1, left reaches (-1, 1). Likewise -11.0843 (the
    # staircase sqrt(13) + sqrt(8) + sqrt(5) + sqrt(2) + 1) on the default 7×7 grid.
    small = PatrolGridParams(half_width=1, num_goals=1, max_steps=10)
    assert discounted_optimal_return(gamma, small) == pytest.approx(-1.0)
    assert discounted_optimal_return(gamma, small) == pytest.approx(optimal_return(small))
    one_goal = PatrolGridParams(half_width=3, num_goals=1, max_steps=1000)
    assert discounted_optimal_return(gamma, one_goal) == pytest.approx(optimal_return(one_goal))


@pytest.mark.parametrize("gamma", [0.3, 0.6, 0.9, 0.95])
@pytest.mark.parametrize(
    "params",
    [
        PatrolGridParams(half_width=2, num_goals=3, max_steps=200),
        PatrolGridParams(half_width=1, num_goals=5, max_steps=7),
        PatrolGridParams(half_width=3, num_goals=4, max_steps=50),
    ],
)
def test_discounted_optimal_return_equals_plain_value_iteration(params, gamma):
    expected = _value_iteration_return(params, gamma, sweeps=1500)
    assert discounted_optimal_return(gamma, params) == pytest.approx(expected, abs=1e-9)


def test_discounted_optimal_return_is_fast_and_cached_and_checks_gamma():
    start = time.perf_counter()
    value = discounted_optimal_return(0.99899)
    assert time.perf_counter() - start < 3.0
    assert discounted_optimal_return(0.99899, PARAMS) == value
    with pytest.raises(ValueError, match="gamma"):
        discounted_optimal_return(1.0)
    with pytest.raises(ValueError, match="gamma"):
        discounted_optimal_return(-0.1)
    with pytest.raises(ValueError, match="num_goals"):
        discounted_optimal_return(0.9, PatrolGridParams(num_goals=0))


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
