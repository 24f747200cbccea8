"""PQN's maths (Gallici et al. 2024, "Simplifying Deep Temporal Difference Learning"), with a
Q-head per discount: the λ-return of a rollout and the squared TD loss.

Small pure functions in rlax's manner: `lambda_returns` walks one environment's rollout ([T]:
`jax.vmap` it over environments and heads); the others are elementwise. They follow
purejaxql's `pqn_gymnax.py` (the reference design: docs/family.md) with one difference that is
a decision (docs/decisions.md): a time limit is a truncation, so the λ-return bootstraps through
it from the true final observation, and only a termination cuts the bootstrap.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def lambda_returns(reward_t: jax.Array, terminated_t: jax.Array, truncated_t: jax.Array,
                   max_q_t: jax.Array, *, gamma, lambda_) -> jax.Array:
    """Peng's Q(λ) returns of one environment's rollout, computed backwards (PQN's target;
    Sutton and Barto 2018, eq. 12.3, with max_a Q for the one-step bootstrap):

        G_t = r_t + γ (1 − terminated_t) [(1 − λ) max_a Q(s'_t, a) + λ G_{t+1}],

    with s'_t the true next observation (also at a time limit). Where the episode ended at t
    (terminated or truncated) or t is the rollout's last step, G_{t+1} is not of this episode's
    future, so it is replaced by max_a Q(s'_t, a): G_t = r_t + γ (1 − terminated_t) max_a
    Q(s'_t, a), the one-step target. λ = 0 gives the one-step Q-learning target everywhere;
    λ = 1 the discounted return up to a termination inside the rollout. `jnp.where` keeps the
    target finite whatever Q is at a termination.

    Args:
      reward_t: r_t, [T].
      terminated_t, truncated_t: how step t ended, [T] bool.
      max_q_t: max_a Q(s'_t, a) of this head at the true next observation, [T].
      gamma: this head's discount; lambda_: λ in [0, 1] (keyword-only, so they cannot swap).

    Returns:
      G_t, [T].
    """
    continues = ~(terminated_t | truncated_t)
    continues = continues.at[-1].set(False)  # after the rollout's last step: bootstrap

    def backwards(next_return, step):
        reward, terminated, continues_t, max_q = step
        ahead = jnp.where(continues_t, (1.0 - lambda_) * max_q + lambda_ * next_return, max_q)
        g = reward + jnp.where(terminated, 0.0, gamma * ahead)
        return g, g

    _, returns = jax.lax.scan(backwards, jnp.zeros((), max_q_t.dtype),
                              (reward_t, terminated_t, continues, max_q_t), reverse=True)
    return returns


def squared_td_loss(q_taken: jax.Array, target: jax.Array) -> jax.Array:
    """PQN's loss: ½ mean (Q(s, a) − G)² over a minibatch, [B] each (no target network: G is
    a constant of the rollout)."""
    return 0.5 * jnp.square(q_taken - jax.lax.stop_gradient(target)).mean()

