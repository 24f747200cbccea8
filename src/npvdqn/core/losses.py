"""TD targets and losses for DQN and NPV-DQN, for one transition (`jax.vmap` them over a batch).

Algorithm 1 (and Algorithm 2, once per discount) trains Q(s, a) towards
    y = r                          if the episode terminates at the next step,
    y = r + γ · max_a' Q̂(s', a')   otherwise,
by a gradient step on the squared TD error (y − Q(s, a))². NPV-DQN calls the same functions
twice: with `gamma` for Q and with `gamma_short` for Q'. Only a true termination cuts the
bootstrap; a time limit (truncation) does not (docs/decisions.md), which is why no function
here takes a `truncated` argument.
"""

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax

from npvdqn.config import LOSSES

TD_LOSSES = LOSSES


def _check_q_next(q_next: jax.Array, name: str) -> jax.Array:
    q_next = jnp.asarray(q_next)
    if q_next.ndim != 1:
        raise ValueError(f"{name} must have shape [A] (one transition), got {q_next.shape}.")
    return q_next


def _bootstrapped(
    r_t: jax.Array, terminated_t: jax.Array, next_value: jax.Array, gamma: float
) -> jax.Array:
    # `where` rather than `(1 - terminated) * ...`, so that a terminal target is `r_t` exactly
    # even when the next-state values are not finite.
    terminated_t = jnp.asarray(terminated_t).astype(bool)
    target = jnp.where(terminated_t, r_t, r_t + gamma * next_value)
    return jax.lax.stop_gradient(target)


def q_learning_target(
    r_t: jax.Array, terminated_t: jax.Array, q_next: jax.Array, *, gamma: float
) -> jax.Array:
    """Algorithm 1's `y = r_t + gamma * (1 - terminated_t) * max_a q_next[a]`, one transition.

    `terminated_t` means the episode truly ended at the next state. There is deliberately no
    `truncated` argument: a transition cut by a time limit still bootstraps. The target is
    wrapped in `stop_gradient`, since it is regressed towards, not optimised.

    Args:
      r_t: reward of the transition, scalar.
      terminated_t: whether the next state is terminal, scalar bool (or 0/1).
      q_next: the target network's values Q̂(s', ·), shape `[A]`.
      gamma: the discount factor (`gamma` for Q, `gamma_short` for Q').

    Returns:
      the scalar target y.
    """
    q_next = _check_q_next(q_next, "q_next")
    return _bootstrapped(r_t, terminated_t, jnp.max(q_next), gamma)


def double_q_learning_target(
    r_t: jax.Array,
    terminated_t: jax.Array,
    q_next_target: jax.Array,
    q_next_online: jax.Array,
    *,
    gamma: float,
) -> jax.Array:
    """Double DQN's variant of Algorithm 1's y (van Hasselt et al. 2016), one transition.

    `y = r_t + gamma * (1 - terminated_t) * q_next_target[argmax_a q_next_online[a]]`: the
    online network picks the next action (ties to the lowest index) and the target network
    values it. As in `q_learning_target`, truncation does not cut the bootstrap and the
    target is wrapped in `stop_gradient`.

    Args:
      r_t: reward of the transition, scalar.
      terminated_t: whether the next state is terminal, scalar bool (or 0/1).
      q_next_target: the target network's values Q̂(s', ·), shape `[A]`.
      q_next_online: the online network's values Q(s', ·), shape `[A]`.
      gamma: the discount factor.

    Returns:
      the scalar target y.
    """
    q_next_target = _check_q_next(q_next_target, "q_next_target")
    q_next_online = _check_q_next(q_next_online, "q_next_online")
    if q_next_target.shape != q_next_online.shape:
        raise ValueError(
            f"q_next_target {q_next_target.shape} and q_next_online {q_next_online.shape} "
            "must have the same shape."
        )
    next_action = jnp.argmax(q_next_online)
    return _bootstrapped(r_t, terminated_t, q_next_target[next_action], gamma)


def window_end(terminated: jax.Array, truncated: jax.Array) -> jax.Array:
    """The last step of an n-step window [n] that counts: the first where the episode ended
    (terminated or truncated), else n − 1. The target bootstraps from its next observation."""
    ends = jnp.asarray(terminated, bool) | jnp.asarray(truncated, bool)
    return jnp.where(ends.any(), jnp.argmax(ends), ends.shape[0] - 1).astype(jnp.int32)


def n_step_target(rewards: jax.Array, terminated: jax.Array, truncated: jax.Array,
                  next_value: jax.Array, *, gamma: float) -> jax.Array:
    """The n-step target of one window, for one head with discount `gamma`:

        y = Σ_{j<=m} γ^j r_j + γ^(m+1) V,   m = window_end(terminated, truncated),

    with V the bootstrap value at the next observation of step m, and no bootstrap if step m
    is a true termination. A truncation inside the window ends the sum there too, but the
    target bootstraps through it (V at the true final observation); rewards after an episode's
    end never enter. With n = 1 this is `q_learning_target`'s y.

    Args:
      rewards, terminated, truncated: the window's steps, shape `[n]`.
      next_value: V, scalar (e.g. max_a Q̂(s_{m+1}, a)).
      gamma: the head's discount.
    """
    discounted, last, ends_for_real = _window_sum(rewards, terminated, truncated, gamma)
    target = jnp.where(ends_for_real, discounted, discounted + gamma ** (last + 1) * next_value)
    return jax.lax.stop_gradient(target)


def _window_sum(rewards, terminated, truncated, gamma):
    """(Σ_{j<=m} γ^j r_j, m, whether step m is a true termination) of one window [n]."""
    rewards = jnp.asarray(rewards)
    last = window_end(terminated, truncated)
    steps = jnp.arange(rewards.shape[0])
    discounted = jnp.where(steps <= last, gamma ** steps * rewards, 0.0).sum()
    return discounted, last, jnp.asarray(terminated, bool)[last]


def n_step_return(rewards: jax.Array, terminated: jax.Array, truncated: jax.Array, *,
                  gamma: float) -> tuple[jax.Array, jax.Array]:
    """`n_step_target`'s two parts, for targets that bootstrap a distribution: the discounted
    reward sum G = Σ_{j<=m} γ^j r_j and the bootstrap's discount d = γ^(m+1), 0 where step m
    is a true termination, so that the target is G + d·V. Scalars, from windows [n]."""
    discounted, last, ends_for_real = _window_sum(rewards, terminated, truncated, gamma)
    return discounted, jnp.where(ends_for_real, 0.0, gamma ** (last + 1))


def mse(q_pred: jax.Array, target: jax.Array) -> jax.Array:
    """The paper's squared TD error `(y - Q(s, a))²` (no factor 1/2), elementwise."""
    return jnp.square(target - q_pred)


def huber(q_pred: jax.Array, target: jax.Array, *, delta: float = 1.0) -> jax.Array:
    """`optax.huber_loss(q_pred, target, delta)`: `0.5 x²` for `|x| <= delta` and
    `0.5 delta² + delta (|x| - delta)` beyond, `x = y - Q(s, a)`; inside `delta` it is half the
    `mse` value (the usual Huber convention)."""
    return optax.huber_loss(q_pred, target, delta=delta)


def loss_function(loss: str, *, huber_delta: float = 1.0
                  ) -> Callable[[jax.Array, jax.Array], jax.Array]:
    """The elementwise TD loss named by the config (`mse` or `huber`), chosen once."""
    if loss not in TD_LOSSES:
        raise ValueError(f"loss must be one of {TD_LOSSES}, got {loss!r}.")
    return mse if loss == "mse" else functools.partial(huber, delta=huber_delta)


def td_loss(
    q_pred: jax.Array, target: jax.Array, *, loss: str = "mse", huber_delta: float = 1.0
) -> jax.Array:
    """Per-element loss between Q(s, a) and its target y (Algorithm 1's gradient step):
    `loss_function(loss, huber_delta=…)(q_pred, target)`.

    Args:
      q_pred: predicted Q(s, a), any shape.
      target: the target y, the shape of `q_pred`.
      loss: `"mse"` (`mse`) or `"huber"` (`huber`); a Python string.
      huber_delta: where the Huber loss turns linear, > 0.

    Returns:
      the loss, the shape of `q_pred`; the learner averages it over the batch.
    """
    return loss_function(loss, huber_delta=huber_delta)(q_pred, target)
