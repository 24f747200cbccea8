"""The schedules of a run as pure functions of the 0-based environment step: ε, when a gradient
step follows, when the target networks are copied. Every runner asks these, so the schedules are
the same whoever steps the environment."""

from __future__ import annotations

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
