"""Distributional heads' maths for one transition (`jax.vmap` them over a batch and the heads):
C51's categorical projection and cross-entropy (Bellemare et al. 2017), QR-DQN's quantile Huber
loss (Dabney et al. 2018), and each head's expected Q, the value every acting rule reads.

A target is written from a window's discounted reward sum G and its bootstrap discount d
(γ^(m+1), or 0 where the window truly ends; `losses.n_step_return`): the target's atoms are
G + d·z, so the 1-step, n-step and terminal cases are one function, each head with its own γ.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.config import Config


def head_supports(v_min: float, v_max: float, atoms: int, gammas: Sequence[float]
                  ) -> np.ndarray:
    """Each head's C51 support [H, Z]: `atoms` evenly spaced atoms on [v_min, v_max] for the
    long head (gammas[0]); a short head's scaled by (1 − γ₀)/(1 − γₕ), the ratio of the
    horizons' largest returns, so that every head has its atoms where its returns lie
    (docs/decisions.md)."""
    base = np.linspace(v_min, v_max, atoms, dtype=np.float64)
    scales = [(1.0 - gammas[0]) / (1.0 - g) for g in gammas]
    return np.stack([base * scale for scale in scales]).astype(np.float32)


def categorical_projection(values: jax.Array, probs: jax.Array, support: jax.Array
                           ) -> jax.Array:
    """The L2 projection (Bellemare et al.'s Φ) of the distribution with probability `probs`
    [Z'] on atoms `values` [Z'] onto the evenly spaced `support` [Z]: each atom's mass, after
    clipping it to [support[0], support[-1]], is split between its two neighbouring atoms in
    proportion to its nearness (rlax's `categorical_l2_project` for an even support).

    Each atom's mass goes to its two neighbours only, added by index, rather than through a
    dense [Z, Z'] table of nearnesses: the table's sum was most of a C51 or Rainbow update's
    time on the CPU (docs/family.md, "Cost")."""
    z = support.shape[0]
    delta = support[1] - support[0]
    position = (jnp.clip(values, support[0], support[-1]) - support[0]) / delta  # [Z'] in [0, Z-1]
    lower = jnp.clip(jnp.floor(position), 0, z - 2)
    upper_share = jnp.clip(position - lower, 0.0, 1.0)
    lower = lower.astype(jnp.int32)
    projected = jnp.zeros(z, probs.dtype).at[lower].add(probs * (1.0 - upper_share))
    return projected.at[lower + 1].add(probs * upper_share)  # [Z]


def categorical_target(reward_sum: jax.Array, discount: jax.Array, logits_next: jax.Array,
                       support: jax.Array) -> jax.Array:
    """C51's target probabilities [Z]: the next distribution (softmax of `logits_next` [Z],
    on `support` [Z]) moved to G + d·z and projected back onto `support`."""
    target = categorical_projection(reward_sum + discount * support,
                                    jax.nn.softmax(logits_next), support)
    return jax.lax.stop_gradient(target)


def categorical_loss(logits: jax.Array, target: jax.Array) -> jax.Array:
    """The cross-entropy −Σᵢ pᵢ log softmax(logits)ᵢ of the target probabilities [Z] and the
    predicted logits [Z]: C51's loss, and Rainbow's priority."""
    return -(target * jax.nn.log_softmax(logits)).sum()


def categorical_mean(logits: jax.Array, support: jax.Array) -> jax.Array:
    """The expected value Σᵢ softmax(logits)ᵢ zᵢ over the last axis (logits [..., Z])."""
    return (jax.nn.softmax(logits, axis=-1) * support).sum(axis=-1)


def quantile_midpoints(quantiles: int) -> np.ndarray:
    """QR-DQN's quantile midpoints τ̂ᵢ = (2i + 1)/(2N), i < N, [N]."""
    return ((2 * np.arange(quantiles) + 1) / (2 * quantiles)).astype(np.float32)


def quantile_target(reward_sum: jax.Array, discount: jax.Array, quantiles_next: jax.Array
                    ) -> jax.Array:
    """QR-DQN's target quantiles [N]: G + d·θⱼ(s', a*), exactly G where d is 0 (the window
    truly ended), even when the next values are not finite."""
    target = jnp.where(discount > 0, reward_sum + discount * quantiles_next, reward_sum)
    return jax.lax.stop_gradient(target)


def quantile_huber_loss(quantiles: jax.Array, target: jax.Array, tau: jax.Array, *,
                        kappa: float = 1.0) -> jax.Array:
    """Dabney et al.'s quantile Huber loss Σᵢ meanⱼ |τ̂ᵢ − 1{uᵢⱼ < 0}| L_κ(uᵢⱼ)/κ,
    uᵢⱼ = target[j] − quantiles[i], L_κ the Huber loss (½u² inside κ); quantiles [N], tau [N]
    their midpoints, target [N']. With κ = 1, rlax's `quantile_regression_loss`."""
    u = target[None, :] - quantiles[:, None]  # [N, N']
    abs_u = jnp.abs(u)
    huber = jnp.where(abs_u <= kappa, 0.5 * u ** 2, kappa * (abs_u - 0.5 * kappa))
    weight = jnp.abs(tau[:, None] - jax.lax.stop_gradient((u < 0).astype(u.dtype)))
    return (weight * huber / kappa).mean(axis=-1).sum()


class Head(NamedTuple):
    """A distributional head's functions over every head [H] and transition [B] (`make_head`):
    Z outputs per action, long head first."""

    atoms: int  # Z: outputs per action
    expected: Callable[[jax.Array], jax.Array]  # outputs [H, ..., A, Z] -> Q [H, ..., A]
    # (G [H, B], d [H, B], next outputs of the chosen actions [H, B, Z]) -> target [H, B, Z]
    target: Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
    target_mean: Callable[[jax.Array], jax.Array]  # target [H, B, Z] -> its mean [H, B]
    loss: Callable[[jax.Array, jax.Array], jax.Array]  # (taken [H, B, Z], target) -> [H, B]


def _every_head_and_transition(fn, supports: jax.Array | None = None):
    """`fn(*arrays[h, i])` for every head h and transition i, with `supports[h]` last when
    given (each head's own support)."""
    if supports is None:
        return jax.vmap(jax.vmap(fn))

    def one_head(*arrays):  # each array [B, ...], then the head's support [Z]
        *arrays, support = arrays
        return jax.vmap(lambda *a: fn(*a, support))(*arrays)

    return lambda *arrays: jax.vmap(one_head)(*arrays, supports)


def make_head(config: Config) -> Head:
    """The config's distributional head (`c51` or `qr`), chosen once. C51's supports are
    `head_supports` of the config's discounts (a growing long discount keeps its end's)."""
    if config.distributional == "c51":
        supports = jnp.asarray(head_supports(config.v_min, config.v_max, config.atoms,
                                             config.gammas))  # [H, Z]
        return Head(
            config.atoms,
            lambda outputs: jax.vmap(categorical_mean)(outputs, supports),
            _every_head_and_transition(categorical_target, supports),
            lambda target: (target * supports[:, None, :]).sum(axis=-1),
            _every_head_and_transition(categorical_loss))
    tau = jnp.asarray(quantile_midpoints(config.quantiles))
    return Head(
        config.quantiles,
        lambda outputs: outputs.mean(axis=-1),
        _every_head_and_transition(quantile_target),
        lambda target: target.mean(axis=-1),
        _every_head_and_transition(lambda q, t: quantile_huber_loss(q, t, tau)))
