"""The schedules of a run as pure functions of the 0-based environment step: ε, when a gradient
step follows, when the target networks are copied, each head's discount. Every runner asks
these, so the schedules are the same whoever steps the environment."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from npvdqn.config import Config


def epsilon_at(config: Config, step: jax.Array) -> jax.Array:
    """Linear ε schedule from eps_start to eps_end over the first exploration_steps steps."""
    frac = jnp.minimum(1.0, step / config.exploration_steps)
    return config.eps_start + frac * (config.eps_end - config.eps_start)


def learns_at(config: Config, step: jax.Array) -> jax.Array:
    """Whether 0-based environment step `step` is followed by a gradient step."""
    return (step + 1 >= config.learning_starts) & ((step + 1) % config.train_every == 0)


def copies_targets_at(config: Config, step: jax.Array) -> jax.Array:
    """Whether the target networks are copied from the online ones after step `step`."""
    return (step + 1) % config.target_update_every == 0


def growing_gamma_at(config: Config, step: jax.Array) -> jax.Array:
    """François-Lavet et al.'s (2015) growing discount after 0-based step `step`:
    1 − γ multiplied by `gamma_growth` every `gamma_every` steps from `gamma_start`,
    γ(t) = min(gamma, 1 − (1 − gamma_start)·gamma_growth^⌊t / gamma_every⌋)."""
    growths = (jnp.asarray(step) // config.gamma_every).astype(jnp.float32)
    grown = 1.0 - (1.0 - config.gamma_start) * jnp.float32(config.gamma_growth) ** growths
    return jnp.minimum(jnp.float32(config.gamma), grown)


def make_discounts(config: Config) -> Callable[[jax.Array], jax.Array]:
    """Each head's discount [H] (long first) at a gradient step after step `step`, chosen
    once: the config's fixed `gammas`, or with `gamma_schedule="growing"` the long one grown
    by `growing_gamma_at` and the short ones fixed (docs/decisions.md)."""
    fixed = jnp.asarray(config.gammas, jnp.float32)

    def constant(step):
        return fixed

    def growing(step):
        return fixed.at[0].set(growing_gamma_at(config, step))

    return growing if config.gamma_schedule == "growing" else constant
