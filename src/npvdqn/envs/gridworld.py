"""The paper's patrol gridworld as a pure JAX environment, with its exact reference returns.

An agent on the integer grid [-hw, hw]² chases a goal that starts in the top-left corner and,
each time it is reached, moves clockwise to the next corner (docs/decisions.md).
``optimal_return`` and ``random_policy_return`` compute, by finite-horizon dynamic
programming in numpy, the best achievable return and the uniform-random policy's expected
return: the reference lines for learning curves. ``discounted_optimal_return`` computes what
a learner that maximises the discounted return (and bootstraps through time-limit
truncations) can at best score.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

# Action order is the paper's: 0 up, 1 left, 2 down, 3 right.
_MOVES = np.array([[0, 1], [-1, 0], [0, -1], [1, 0]], dtype=np.int32)
# Corner signs in clockwise order starting top-left; the goal index cycles through them.
_CORNER_SIGNS = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]], dtype=np.int32)


@struct.dataclass
class PatrolGridParams:
    """Size, episode length and goal count; the defaults are the paper's."""

    half_width: int = 3
    """Positions are integers in [-half_width, half_width] on both axes (>= 1; 3 is a 7×7 grid)."""
    num_goals: int = 20
    """The episode terminates when this many goals have been collected (>= 1)."""
    max_steps: int = 1000
    """The episode is truncated after this many steps unless it terminated on that step (>= 1)."""


@struct.dataclass
class PatrolGridState:
    """Agent position, which corner the goal is in, goals collected so far, and the step count."""

    position: jax.Array
    """int32[2], the agent's (x, y)."""
    goal_index: jax.Array
    """int32 in 0..3, the goal's corner in clockwise order from (-hw, +hw)."""
    goals_collected: jax.Array
    time: jax.Array


def _goal_position(goal_index: jax.Array, half_width) -> jax.Array:
    return jnp.asarray(_CORNER_SIGNS)[goal_index] * half_width


def _observation(state: PatrolGridState, params: PatrolGridParams) -> jax.Array:
    goal = _goal_position(state.goal_index, params.half_width)
    return jnp.concatenate([state.position, goal]).astype(jnp.float32) / params.half_width


class PatrolGrid:
    """The patrol gridworld with pure, jit- and vmap-able ``reset`` and ``step``.

    ``step`` does not reset itself. ``terminated`` takes precedence: ``truncated`` is true only
    when the step limit is reached on a step that did not collect the last goal.
    """

    def default_params(self) -> PatrolGridParams:
        return PatrolGridParams()

    def num_actions(self, params: PatrolGridParams) -> int:
        return 4

    def observation_shape(self, params: PatrolGridParams) -> tuple[int, ...]:
        return (4,)

    def reset(self, key: jax.Array, params: PatrolGridParams) -> tuple[jax.Array, PatrolGridState]:
        """The start is deterministic (agent at the origin, goal top-left); the key is unused."""
        state = PatrolGridState(
            position=jnp.zeros(2, dtype=jnp.int32),
            goal_index=jnp.int32(0),
            goals_collected=jnp.int32(0),
            time=jnp.int32(0),
        )
        return _observation(state, params), state

    def step(
        self, key: jax.Array, state: PatrolGridState, action: jax.Array, params: PatrolGridParams
    ) -> tuple[jax.Array, PatrolGridState, jax.Array, jax.Array, jax.Array]:
        """Moves, scores the move against the goal in force before it, then advances the goal."""
        goal = _goal_position(state.goal_index, params.half_width)
        moved = state.position + jnp.asarray(_MOVES)[action]
        position = jnp.clip(moved, -params.half_width, params.half_width).astype(jnp.int32)
        reward = -jnp.sqrt(jnp.sum(jnp.square(position - goal).astype(jnp.float32)))
        reached = jnp.all(position == goal)

        next_state = PatrolGridState(
            position=position,
            goal_index=jnp.where(reached, (state.goal_index + 1) % 4, state.goal_index),
            goals_collected=state.goals_collected + reached.astype(jnp.int32),
            time=state.time + 1,
        )
        terminated = next_state.goals_collected >= params.num_goals
        truncated = (next_state.time >= params.max_steps) & ~terminated
        return _observation(next_state, params), next_state, reward, terminated, truncated


def check_params(half_width: int, num_goals: int, max_steps: int) -> None:
    for name, value in (
        ("half_width", half_width),
        ("num_goals", num_goals),
        ("max_steps", max_steps),
    ):
        if value < 1:
            raise ValueError(f"PatrolGridParams.{name} must be >= 1, got {value}")


def _transition_tables(half_width: int, num_goals: int):
    """Per (goals collected c, cell p, action a): reward, next goals collected; next cell per
    (p, a); and the start cell.

    The goal index is always ``goals_collected % 4``, so (cell, goals collected) is the whole
    state; ``num_goals`` collected is the terminal state.
    """
    side = 2 * half_width + 1
    coords = np.arange(-half_width, half_width + 1)
    cells = np.stack(np.meshgrid(coords, coords, indexing="ij"), axis=-1).reshape(-1, 2)  # [P, 2]
    moved = np.clip(cells[:, None, :] + _MOVES[None], -half_width, half_width)  # [P, A, 2]
    next_cell = (moved[..., 0] + half_width) * side + (moved[..., 1] + half_width)  # [P, A]

    collected = np.arange(num_goals)
    goals = _CORNER_SIGNS[collected % 4] * half_width  # [C, 2]
    offset = moved[None] - goals[:, None, None, :]  # [C, P, A, 2]
    reward = -np.sqrt(np.sum(np.square(offset), axis=-1).astype(np.float64))  # [C, P, A]
    reached = np.all(offset == 0, axis=-1)  # [C, P, A]
    next_collected = collected[:, None, None] + reached  # [C, P, A]
    start_cell = half_width * side + half_width
    return reward, next_cell, next_collected, start_cell


def _backward_induction(params: PatrolGridParams | None, backup) -> float:
    params = PatrolGridParams() if params is None else params
    return _cached_backward_induction(
        int(params.half_width), int(params.num_goals), int(params.max_steps), backup
    )


@functools.lru_cache(maxsize=32)
def _cached_backward_induction(half_width: int, num_goals: int, max_steps: int, backup) -> float:
    check_params(half_width, num_goals, max_steps)
    reward, next_cell, next_collected, start_cell = _transition_tables(half_width, num_goals)
    # Row num_goals is the terminal state, worth 0 at every time; so is everything at max_steps.
    value = np.zeros((num_goals + 1, reward.shape[1]))
    for _ in range(max_steps):
        action_values = reward + value[next_collected, next_cell]  # [C, P, A]
        value[:num_goals] = backup(action_values, axis=-1)
    return float(value[0, start_cell])


def optimal_return(params: PatrolGridParams | None = None) -> float:
    """The best undiscounted return from the start within ``max_steps`` steps.

    Exact, by backward induction over (time, cell, goals collected); default params if None.
    """
    return _backward_induction(params, np.max)


def random_policy_return(params: PatrolGridParams | None = None) -> float:
    """The exact expected undiscounted return of the uniform-random policy from the start.

    Exact, by backward induction of the expectation over (time, cell, goals collected), each of
    the four actions weighted 1/4; default params if None.
    """
    return _backward_induction(params, np.mean)


# Relative tolerance under which two action values count as tied (roundoff in the evaluation is
# around 1e-13 relative; genuine differences between distinct sqrt-sums are far larger).
_TIE_TOLERANCE = 1e-9


def _greedy(action_values: np.ndarray, current: np.ndarray | None = None) -> np.ndarray:
    """Lowest-index action within tolerance of the best (or ``current`` if it is one of those)."""
    best = action_values.max(axis=-1, keepdims=True)
    near_best = action_values >= best - _TIE_TOLERANCE * (1.0 + np.abs(best))
    choice = np.argmax(near_best, axis=-1)
    if current is not None:
        keep = np.take_along_axis(near_best, current[..., None], axis=-1)[..., 0]
        choice = np.where(keep, current, choice)
    return choice


def _evaluate_deterministic_policy(
    reward: np.ndarray, successor: np.ndarray, gamma: float
) -> np.ndarray:
    """Exact discounted value of a deterministic policy, by pointer doubling.

    ``reward[s]`` and ``successor[s]`` are the policy's reward and next state; the last state is
    the absorbing terminal state (reward 0, its own successor). After k doublings ``total`` is
    the discounted sum of the first 2^k rewards, ``jump`` the state 2^k steps on and ``factor``
    gamma^(2^k); 64 doublings cover any horizon at which gamma^t is still representable.
    """
    total, jump, factor = reward.copy(), successor.copy(), gamma
    for _ in range(64):
        total = total + factor * total[jump]
        jump = jump[jump]
        factor = factor * factor
        if factor == 0.0:
            break
    return total


@functools.lru_cache(maxsize=32)
def _cached_discounted_optimal_return(
    gamma: float, half_width: int, num_goals: int, max_steps: int
) -> float:
    check_params(half_width, num_goals, max_steps)
    reward, next_cell, next_collected, start_cell = _transition_tables(half_width, num_goals)
    num_cells = reward.shape[1]
    terminal = num_goals * num_cells
    # States are collected * num_cells + cell, with one absorbing terminal state at the end.
    next_state = np.where(
        next_collected >= num_goals, terminal, next_collected * num_cells + next_cell[None]
    ).reshape(terminal, 4)
    flat_reward = reward.reshape(terminal, 4)
    rows = np.arange(terminal)

    # Policy iteration: exact evaluation, greedy improvement keeping tied actions, until stable.
    policy = np.zeros(terminal, dtype=np.int64)
    for _ in range(10_000):
        value = _evaluate_deterministic_policy(
            np.append(flat_reward[rows, policy], 0.0),
            np.append(next_state[rows, policy], terminal),
            gamma,
        )
        action_values = flat_reward + gamma * value[next_state]
        improved = _greedy(action_values, policy)
        if np.array_equal(improved, policy):
            break
        policy = improved
    else:  # pragma: no cover - policy iteration converges in a handful of steps
        raise RuntimeError("policy iteration did not converge")

    # Roll out the greedy policy (ties to the lowest action index, as jnp.argmax breaks them).
    greedy = _greedy(action_values)
    state, total = int(start_cell), 0.0
    for _ in range(max_steps):
        action = greedy[state]
        total += float(flat_reward[state, action])
        state = int(next_state[state, action])
        if state == terminal:
            break
    return total


def discounted_optimal_return(gamma: float, params: PatrolGridParams | None = None) -> float:
    """The undiscounted episode return of the policy that is optimal for discount ``gamma``.

    The policy is the greedy one for Q*_gamma of the infinite-horizon discounted MDP whose state
    is (agent cell, goal index, goals collected): the step limit is *not* part of the state, and
    collecting ``num_goals`` goals is terminal (value 0). That is exactly the objective of an
    agent that bootstraps through time-limit truncations, as our DQN does. Q*_gamma is computed
    exactly by policy iteration in numpy; ties are broken towards the lowest action index (as
    ``jnp.argmax`` does). The policy is then rolled out deterministically from the start for at
    most ``max_steps`` steps (stopping at termination) and its *undiscounted* rewards summed.
    Cached per (gamma, params); default params if None; requires 0 <= gamma < 1.

    Why it matters: a discounted learner need not want what the undiscounted return measures.
    With gamma = 0.99, hovering one cell from the first goal (bumping into the border, reward -1
    per step, discounted value -1/(1 - gamma) = -100) is worth more than collecting it and
    patrolling (about -2.5 per step until all goals are collected). So a gamma = 0.99 learner's
    *best* policy scores -1006.08 over 1,000 steps, not ``optimal_return()`` (-296.08). With the
    default params the discounted optimum switches from hovering to patrolling (and then scores
    exactly ``optimal_return()``) at a break-even discount of about 0.99553; every gamma in
    (0, 0.99553) hovers. tests/test_gridworld.py computes these numbers independently.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    params = PatrolGridParams() if params is None else params
    return _cached_discounted_optimal_return(
        float(gamma), int(params.half_width), int(params.num_goals), int(params.max_steps)
    )
