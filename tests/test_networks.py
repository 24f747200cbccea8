"""The Q-networks: both layouts give q[H, ..., A] for any number of heads, and the dueling
aggregation Q = V + A - mean(A), by hand."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn.core.networks import dueling_q, make_q_network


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
