"""The Q-networks: both layouts give q[H, ..., A] for any number of heads (and [H, ..., A, Z]
with Z atoms), the dueling aggregation Q = V + A - mean(A) by hand, and the noisy layers'
initial values and noise."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn.core.networks import dueling_distribution, dueling_q, make_q_network, scaled_noise


def test_dueling_aggregation_by_hand():
    # V = 2, A = (1, 3, -1), mean 1: Q = 2 + (0, 2, -2) = (2, 4, 0).
    np.testing.assert_allclose(dueling_q(jnp.array([2.0, 1.0, 3.0, -1.0])), [2.0, 4.0, 0.0])
    # Batched over leading axes; a constant advantage leaves Q = V.
    np.testing.assert_allclose(dueling_q(jnp.array([[[5.0, 7.0, 7.0]]])), [[[5.0, 5.0]]])


@pytest.mark.parametrize("layout", ["separate", "shared"])
@pytest.mark.parametrize("dueling", [False, True])
@pytest.mark.parametrize("heads", [1, 3, 5])
def test_every_layout_gives_one_q_vector_per_head(layout, dueling, heads):
    network = make_q_network(4, (16,), num_horizons=heads, layout=layout, dueling=dueling)
    params = network.init(jax.random.key(0), jnp.zeros(3))
    assert network.apply(params, jnp.zeros(3)).shape == (heads, 4)
    assert network.apply(params, jnp.zeros((7, 3))).shape == (heads, 7, 4)
    if heads > 1:  # the heads are not copies of each other
        q = network.apply(params, jnp.ones(3))
        assert not np.allclose(q[0], q[1])


@pytest.mark.parametrize("layout", ["separate", "shared"])
@pytest.mark.parametrize("dueling", [False, True])
def test_distributional_networks_give_atoms_per_action(layout, dueling):
    network = make_q_network(4, (16,), num_horizons=2, layout=layout, dueling=dueling, atoms=5)
    params = network.init(jax.random.key(0), jnp.zeros(3))
    assert network.apply(params, jnp.zeros((7, 3))).shape == (2, 7, 4, 5)


def test_dueling_distribution_aggregates_atom_by_atom():
    # Two atoms; V = (2, 0), A = ((1, 0), (3, 2)), means (2, 1): Q = ((1, -1), (3, 1)).
    streams = jnp.array([[2.0, 0.0], [1.0, 0.0], [3.0, 2.0]])
    np.testing.assert_allclose(dueling_distribution(streams), [[1.0, -1.0], [3.0, 1.0]])


def test_noisy_layer_initial_bounds_and_noise_shapes():
    # Fortunato et al.'s factorised init: μ ~ U[-1/√p, 1/√p], σ = σ₀/√p; p = 16 inputs:
    # bound 0.25, σ = 0.5/4 = 0.125 (first layer p = 16, last p = 8: 1/√8, 0.5/√8).
    network = make_q_network(3, (8,), num_horizons=2, layout="separate", noisy_sigma0=0.5)
    params = network.init(jax.random.key(0), jnp.zeros(16))["params"]
    first, last = params["NoisyDense_0"], params["NoisyDense_1"]
    assert first["kernel_mu"].shape == (2, 16, 8) and last["kernel_mu"].shape == (2, 8, 3)
    assert np.abs(first["kernel_mu"]).max() <= 0.25 and np.abs(first["bias_mu"]).max() <= 0.25
    np.testing.assert_allclose(first["kernel_sigma"], 0.125)
    np.testing.assert_allclose(first["bias_sigma"], 0.125)
    np.testing.assert_allclose(last["kernel_sigma"], 0.5 / np.sqrt(8), rtol=1e-6)
    assert np.abs(last["kernel_mu"]).max() <= 1 / np.sqrt(8)
    # Noise: one f(ε) vector per layer's inputs and outputs, 16 + 8 + 8 + 3 numbers.
    assert scaled_noise(jax.random.key(1), 35).shape == (35,)
    obs = jnp.ones((5, 16))
    mean = network.apply({"params": params}, obs)
    noisy = network.apply({"params": params}, obs, jax.random.key(1))
    assert noisy.shape == mean.shape == (2, 5, 3)
    assert not np.allclose(noisy, mean)
    np.testing.assert_array_equal(noisy, network.apply({"params": params}, obs,
                                                       jax.random.key(1)))


def test_noise_is_computed_once_not_again_for_each_weight():
    # XLA's CPU fusion may copy cheap operations into every element of the operation that
    # uses them: the noise's hash and inverse error function then ran once per weight of
    # the 120 x 84 outer product f(ε_in) f(ε_out)ᵀ, 10-30x slower steps (scaled_noise's
    # docstring). The compiled forward pass must hash no key inside a weight-sized fusion.
    network = make_q_network(4, (120, 84), num_horizons=2, layout="separate",
                             noisy_sigma0=0.5)
    obs = jnp.ones((32, 20))
    params = network.init(jax.random.key(0), obs[0])
    text = (jax.jit(lambda p, key: network.apply(p, obs, key))
            .lower(params, jax.random.key(1)).compile().as_text())
    computations = re.split(r"\n(?=\S)", text)
    weight_sized = [c for c in computations if c.startswith("%fused")
                    and "120,84]" in c.splitlines()[0]]
    assert weight_sized, "no fusion of the 120 x 84 weights to check"
    assert not [c for c in weight_sized if " xor(" in c or "shift-left(" in c]
