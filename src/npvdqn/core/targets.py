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


def _every_head(target, shared: tuple, per_head: tuple, gammas: jax.Array) -> jax.Array:
    """`target(*shared[i], *per_head[h, i], gamma=gammas[h])` for every head h and transition
    i, [H, B]: `shared` arrays [B, ...] are the same for every head (the rewards, the flags),
    `per_head` ones [H, B, ...] are each head's own (its values)."""
    def one_head(head_arrays, gamma):
        return jax.vmap(lambda *arrays: target(*arrays, gamma=gamma))(*shared, *head_arrays)

    return jax.vmap(one_head)(per_head, gammas)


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
    return _every_head(losses.q_learning_target, (reward, terminated), (q_next,), gammas)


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
    return _every_head(losses.double_q_learning_target, (reward, terminated),
                       (q_next_target, q_next_online), gammas)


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
    return _every_head(losses.n_step_target, (rewards, terminated, truncated), (next_values,),
                       gammas)


def n_step_returns(rewards: jax.Array, terminated: jax.Array, truncated: jax.Array, *,
                   gammas: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Each head's discounted reward sum G and bootstrap discount d (`losses.n_step_return`),
    each [H, B], from windows [B, n] (1-step transitions as windows of one step)."""
    return _every_head(losses.n_step_return, (rewards, terminated, truncated), (), gammas)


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
