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


def dueling_q(streams: jax.Array) -> jax.Array:
    """Q from a dueling head's outputs [..., 1 + A]: value V (first) and advantages A_a,
    Q_a = V + A_a − mean_b A_b (Wang et al. 2016, the mean-subtracted aggregation)."""
    value, advantage = streams[..., :1], streams[..., 1:]
    return value + advantage - advantage.mean(axis=-1, keepdims=True)


def make_q_network(num_actions: int, hidden: Sequence[int], *, num_horizons: int,
                   layout: str = "separate", dueling: bool = False) -> QNetwork:
    """Build the Q-function(s) of every horizon in the given layout.

    With `dueling`, each head's last layer has two linear streams on the last hidden layer, a
    value and one advantage per action, aggregated by `dueling_q`.
    """
    outputs = num_actions + 1 if dueling else num_actions
    to_q = dueling_q if dueling else (lambda x: x)
    if layout == "separate":
        # One independent MLP per horizon, parameters stacked on a leading axis so that all
        # horizons are evaluated as one batched computation.
        mlp = MLP(tuple(hidden), outputs)

        def init(key, obs):
            return jax.vmap(mlp.init, in_axes=(0, None))(jax.random.split(key, num_horizons), obs)

        def apply(params, obs):
            return to_q(jax.vmap(mlp.apply, in_axes=(0, None))(params, obs))

    elif layout == "shared":
        mlp = MLP(tuple(hidden), outputs * num_horizons)

        def init(key, obs):
            return mlp.init(key, obs)

        def apply(params, obs):
            q = mlp.apply(params, obs)  # [..., H*O]
            q = q.reshape(*q.shape[:-1], num_horizons, outputs)  # [..., H, O]
            return to_q(jnp.moveaxis(q, -2, 0))  # [H, ..., A]

    else:
        raise ValueError(f"invalid layout={layout!r}: allowed: separate, shared")
    return QNetwork(init, apply, num_horizons)
