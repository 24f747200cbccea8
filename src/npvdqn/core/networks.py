"""Q-networks: one MLP per horizon (`separate`) or one trunk with a head per horizon (`shared`).

Both layouts expose the same two functions, so the trainer never branches on the layout:
`init(key, obs) -> params` and `apply(params, obs[..., D]) -> q[H, ..., A]`, H being the number
of horizons (1 for DQN, 2 for NPV-DQN, long horizon first).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    """A ReLU multilayer perceptron with a linear output layer."""

    hidden: Sequence[int]
    num_outputs: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.num_outputs)(x)


class QNetwork(NamedTuple):
    init: Callable[[jax.Array, jax.Array], object]
    apply: Callable[[object, jax.Array], jax.Array]
    num_horizons: int


def make_q_network(num_actions: int, hidden: Sequence[int], *, num_horizons: int,
                   layout: str = "separate") -> QNetwork:
    """Build the Q-function(s) of every horizon in the given layout."""
    if layout == "separate":
        # One independent MLP per horizon, parameters stacked on a leading axis so that all
        # horizons are evaluated as one batched computation.
        mlp = MLP(tuple(hidden), num_actions)

        def init(key, obs):
            return jax.vmap(mlp.init, in_axes=(0, None))(jax.random.split(key, num_horizons), obs)

        def apply(params, obs):
            return jax.vmap(mlp.apply, in_axes=(0, None))(params, obs)

    elif layout == "shared":
        mlp = MLP(tuple(hidden), num_actions * num_horizons)

        def init(key, obs):
            return mlp.init(key, obs)

        def apply(params, obs):
            q = mlp.apply(params, obs)  # [..., H*A]
            q = q.reshape(*q.shape[:-1], num_horizons, num_actions)  # [..., H, A]
            return jnp.moveaxis(q, -2, 0)  # [H, ..., A]

    else:
        raise ValueError(f"invalid layout={layout!r}: allowed: separate, shared")
    return QNetwork(init, apply, num_horizons)
