"""Q-networks: one MLP per horizon (`separate`) or one trunk with a head per horizon (`shared`).

Both layouts expose the same two functions, so the trainer never branches on the layout:
`init(key, obs) -> params` and `apply(params, obs[..., D], noise=None) -> q[H, ..., A]`, H being
the number of horizons (1 for DQN, 2 for NPV-DQN, long horizon first). A distributional
network (`atoms` = Z) gives Z numbers per action, `[H, ..., A, Z]` (a head's logits or
quantiles). A noisy network (`noisy_sigma0`, Fortunato et al. 2018) draws its layers' noise from
the key `noise` (None: the mean weights).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


class MLP(nn.Module):
    """A ReLU multilayer perceptron with a linear output layer."""

    hidden: Sequence[int]
    num_outputs: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.num_outputs)(x)


def scaled_noise(key: jax.Array, n: int) -> jax.Array:
    """Fortunato et al.'s factorised noise f(ε) = sign(ε)·√|ε|, ε ~ N(0, 1), shape [n].

    The noise is summed with zeros along a new axis, which changes no value: a reduction is
    an operation XLA does not copy into the operations that use its result, so the noise is
    computed once. Without it XLA's CPU fusion recomputed the whole chain (the key's hash and
    the inverse error function) for every weight of each layer's outer product
    f(ε_in) f(ε_out)ᵀ, and a noisy step ran 10 to 30 times slower (docs/family.md, "Cost")."""
    eps = jax.random.normal(key, (n,), jnp.float32)
    noise = jnp.sign(eps) * jnp.sqrt(jnp.abs(eps))
    return jnp.stack([noise, jnp.zeros_like(noise)]).sum(axis=0)


class NoisyDense(nn.Module):
    """A factorised Gaussian noisy linear layer (Fortunato et al. 2018, §3.2):
    w = μ_w + σ_w ⊙ f(ε_in) f(ε_out)ᵀ, b = μ_b + σ_b ⊙ f(ε_out), with μ ~ U[−1/√p, 1/√p] and
    σ = σ₀/√p at initialisation (p inputs); `noise` is (f(ε_in) [p], f(ε_out) [features]),
    one sample per call shared by the batch, or None for the mean weights."""

    features: int
    sigma0: float

    @nn.compact
    def __call__(self, x: jax.Array, noise: tuple[jax.Array, jax.Array] | None) -> jax.Array:
        n_in = x.shape[-1]
        bound = 1.0 / n_in ** 0.5

        def uniform(key, shape):
            return jax.random.uniform(key, shape, jnp.float32, -bound, bound)

        sigma = nn.initializers.constant(self.sigma0 / n_in ** 0.5)
        kernel_mu = self.param("kernel_mu", uniform, (n_in, self.features))
        bias_mu = self.param("bias_mu", uniform, (self.features,))
        kernel_sigma = self.param("kernel_sigma", sigma, (n_in, self.features))
        bias_sigma = self.param("bias_sigma", sigma, (self.features,))
        if noise is None:
            return x @ kernel_mu + bias_mu
        eps_in, eps_out = noise
        kernel = kernel_mu + kernel_sigma * jnp.outer(eps_in, eps_out)
        return x @ kernel + bias_mu + bias_sigma * eps_out


class NoisyMLP(nn.Module):
    """`MLP` with every linear layer a `NoisyDense`; the noise of all its layers is one draw of
    `scaled_noise` from the key `noise` (one hash, not one per layer), cut into each layer's
    (ε_in, ε_out)."""

    hidden: Sequence[int]
    num_outputs: int
    sigma0: float

    @nn.compact
    def __call__(self, x: jax.Array, noise: jax.Array | None = None) -> jax.Array:
        widths = (*self.hidden, self.num_outputs)
        sizes = [n for n_in, n_out in zip((x.shape[-1], *self.hidden), widths, strict=True)
                 for n in (n_in, n_out)]
        if noise is None:
            layer_noise = [None] * len(widths)
        else:
            parts = jnp.split(scaled_noise(noise, sum(sizes)), np.cumsum(sizes)[:-1])
            layer_noise = list(zip(parts[::2], parts[1::2], strict=True))
        for i, (width, eps) in enumerate(zip(widths, layer_noise, strict=True)):
            x = NoisyDense(width, self.sigma0)(x, eps)
            if i < len(self.hidden):
                x = nn.relu(x)
        return x


class QNetwork(NamedTuple):
    init: Callable[[jax.Array, jax.Array], object]
    apply: Callable[..., jax.Array]  # (params, obs, noise key or None)
    num_horizons: int


def dueling_q(streams: jax.Array) -> jax.Array:
    """Q from a dueling head's outputs [..., 1 + A]: value V (first) and advantages A_a,
    Q_a = V + A_a − mean_b A_b (Wang et al. 2016, the mean-subtracted aggregation)."""
    value, advantage = streams[..., :1], streams[..., 1:]
    return value + advantage - advantage.mean(axis=-1, keepdims=True)


def dueling_distribution(streams: jax.Array) -> jax.Array:
    """`dueling_q` atom by atom, as Rainbow aggregates its distributions: streams
    [..., 1 + A, Z] (value first) to [..., A, Z] (logits or quantiles)."""
    return jnp.swapaxes(dueling_q(jnp.swapaxes(streams, -1, -2)), -1, -2)


def make_q_network(num_actions: int, hidden: Sequence[int], *, num_horizons: int,
                   layout: str = "separate", dueling: bool = False, atoms: int | None = None,
                   noisy_sigma0: float | None = None) -> QNetwork:
    """Build the Q-function(s) of every horizon in the given layout.

    With `dueling`, each head's last layer has two linear streams on the last hidden layer, a
    value and one advantage per action, aggregated by `dueling_q` (by `dueling_distribution`
    with `atoms`). With `atoms` = Z, each action has Z outputs; with `noisy_sigma0`, every
    layer is a `NoisyDense` and `apply` takes the noise key.
    """
    streams = num_actions + 1 if dueling else num_actions
    if atoms is None:
        outputs, to_q = streams, dueling_q if dueling else (lambda x: x)
    else:
        def to_q(x):  # [..., streams·Z] -> [..., A, Z]
            x = x.reshape(*x.shape[:-1], streams, atoms)
            return dueling_distribution(x) if dueling else x

        outputs = streams * atoms
    widths = tuple(hidden)

    def module(num_outputs):
        if noisy_sigma0 is None:
            return MLP(widths, num_outputs)
        return NoisyMLP(widths, num_outputs, noisy_sigma0)

    if layout == "separate":
        # One independent MLP per horizon, parameters stacked on a leading axis so that all
        # horizons are evaluated as one batched computation.
        mlp = module(outputs)

        def init(key, obs):
            return jax.vmap(mlp.init, in_axes=(0, None))(jax.random.split(key, num_horizons), obs)

        def apply(params, obs, noise=None):
            if noisy_sigma0 is None or noise is None:
                return to_q(jax.vmap(mlp.apply, in_axes=(0, None))(params, obs))
            keys = jax.random.split(noise, num_horizons)  # each head its own noise
            return to_q(jax.vmap(mlp.apply, in_axes=(0, None, 0))(params, obs, keys))

    elif layout == "shared":
        mlp = module(outputs * num_horizons)

        def init(key, obs):
            return mlp.init(key, obs)

        def apply(params, obs, noise=None):
            q = mlp.apply(params, obs) if noisy_sigma0 is None else mlp.apply(params, obs, noise)
            # q: [..., H*O]
            q = q.reshape(*q.shape[:-1], num_horizons, outputs)  # [..., H, O]
            return to_q(jnp.moveaxis(q, -2, 0))  # [H, ..., A] (or [H, ..., A, Z])

    else:
        raise ValueError(f"invalid layout={layout!r}: allowed: separate, shared")
    return QNetwork(init, apply, num_horizons)
