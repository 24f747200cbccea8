"""The paper's patrol gridworld as a pure JAX environment, with its exact reference returns.

An agent on the integer grid [-hw, hw]² chases a goal that starts in the top-left corner and,
each time it is reached, moves clockwise to the next corner (SPEC.md §3). ``optimal_return`` and
``random_policy_return`` compute, by finite-horizon dynamic programming in numpy, the best
achievable return and the uniform-random policy's expected return: the reference lines for
learning curves.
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


def _check_params(half_width: int, num_goals: int, max_steps: int) -> None:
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
    _check_params(half_width, num_goals, max_steps)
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
