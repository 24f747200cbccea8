"""TD targets of every head at once: `losses`' one-transition targets mapped over a minibatch
[B] and over the heads [H], each head with its own discount.

The learner (`agent.make_agent`) picks one of `one_step_targets`, `double_q_targets` and
`n_step_targets` once, from the config; each takes the network's values already computed, so
nothing here knows of networks or parameters. Shapes: H heads (long first), B transitions,
A actions, n window steps, D observation features.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npvdqn.core import losses


def one_step_targets(reward: jax.Array, terminated: jax.Array, q_next: jax.Array, *,
                     gammas: jax.Array) -> jax.Array:
    """Each head's Algorithm 1 target rᵢ + γₕ max_a Q̂ₕ(s'ᵢ, a) (`losses.q_learning_target`).

    Args:
      reward, terminated: the transitions', shape `[B]`.
      q_next: the target networks' values Q̂(s', ·), shape `[H, B, A]`.
      gammas: each head's discount, shape `[H]`.

    Returns:
      the targets, shape `[H, B]`.
    """
    per_transition = jax.vmap(
        lambda r, d, qt, g: losses.q_learning_target(r, d, qt, gamma=g),
        in_axes=(0, 0, 0, None))
    per_head = jax.vmap(per_transition, in_axes=(None, None, 0, 0))
    return per_head(reward, terminated, q_next, gammas)  # [H, B]


def double_q_targets(reward: jax.Array, terminated: jax.Array, q_next_target: jax.Array,
                     q_next_online: jax.Array, *, gammas: jax.Array) -> jax.Array:
    """Double DQN's targets (`losses.double_q_learning_target`): each head's next action by its
    online network, its value by its target network.

    Args:
      reward, terminated: the transitions', shape `[B]`.
      q_next_target, q_next_online: Q̂(s', ·) and Q(s', ·), shape `[H, B, A]`.
      gammas: each head's discount, shape `[H]`.

    Returns:
      the targets, shape `[H, B]`.
    """
    per_transition = jax.vmap(
        lambda r, d, qt, qo, g: losses.double_q_learning_target(r, d, qt, qo, gamma=g),
        in_axes=(0, 0, 0, 0, None))
    per_head = jax.vmap(per_transition, in_axes=(None, None, 0, 0, 0))
    return per_head(reward, terminated, q_next_target, q_next_online, gammas)  # [H, B]


def n_step_targets(rewards: jax.Array, terminated: jax.Array, truncated: jax.Array,
                   next_values: jax.Array, *, gammas: jax.Array) -> jax.Array:
    """Each head's n-step target with its own γₕ (`losses.n_step_target`).

    Args:
      rewards, terminated, truncated: the windows' steps, shape `[B, n]`.
      next_values: each head's bootstrap value at each window's end (`bootstrap_values` of
        the values at `window_end_observations`), shape `[H, B]`.
      gammas: each head's discount, shape `[H]`.

    Returns:
      the targets, shape `[H, B]`.
    """
    per_transition = jax.vmap(
        lambda r, d, c, v, g: losses.n_step_target(r, d, c, v, gamma=g),
        in_axes=(0, 0, 0, 0, None))
    per_head = jax.vmap(per_transition, in_axes=(None, None, None, 0, 0))
    return per_head(rewards, terminated, truncated, next_values, gammas)  # [H, B]


def bootstrap_values(q_next: jax.Array, q_next_online: jax.Array | None = None) -> jax.Array:
    """Each head's bootstrap value [H, B] from values [H, B, A]: max_a Q̂(s', a), or with the
    online values Double DQN's Q̂(s', argmax_a Q(s', a)) (ties to the lowest index)."""
    if q_next_online is None:
        return q_next.max(axis=-1)
    chosen = jnp.argmax(q_next_online, axis=-1)[..., None]
    return jnp.take_along_axis(q_next, chosen, axis=-1)[..., 0]


def window_end_observations(next_obs: jax.Array, terminated: jax.Array,
                            truncated: jax.Array) -> jax.Array:
    """The observation [B, D] each window [B, n] bootstraps from: the next observation of its
    last counted step (`losses.window_end`), from `next_obs` [B, n, D]."""
    last = jax.vmap(losses.window_end)(terminated, truncated)  # [B]
    return jnp.take_along_axis(next_obs, last[:, None, None], axis=1)[:, 0]
