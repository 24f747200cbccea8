"""The distributional heads' maths on hand-worked literals (rlax style), and rlax's own values.

rlax 0.1.9 installs beside this project's JAX (0.10.2) but brings distrax, TensorFlow
Probability, dm-tree and chex (~70 MB), so it is not a dependency: the values its
`categorical_l2_project` and `quantile_regression_loss` gave on these inputs (computed once in a
throwaway venv, docs/libraries.md) are pinned below beside the worked ones.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn.core.distributional import (
    categorical_loss,
    categorical_mean,
    categorical_projection,
    categorical_target,
    head_supports,
    quantile_huber_loss,
    quantile_midpoints,
    quantile_target,
)

SUPPORT = jnp.array([-1.0, 0.0, 1.0])
PROBS = jnp.array([0.2, 0.3, 0.5])


@pytest.mark.parametrize("reward, discount, expected, rlax_value", [
    # γ = 0.5, between atoms: atoms 0.5 + 0.5·[-1, 0, 1] = [0, 0.5, 1]; 0 keeps 0.2 on atom 0,
    # 0.5 splits 0.3 evenly between 0 and 1, 1 keeps 0.5: [0, 0.2 + 0.15, 0.15 + 0.5].
    (0.5, 0.5, [0.0, 0.35, 0.65], [0.0, 0.3500000238418579, 0.6499999761581421]),
    # γ = 0.9: atoms [-0.4, 0.5, 1.4]; -0.4 gives 0.4·0.2 to -1 and 0.6·0.2 to 0; 1.4 is
    # outside and clips to 1: [0.08, 0.12 + 0.15, 0.15 + 0.5].
    (0.5, 0.9, [0.08, 0.27, 0.65], [0.07999999821186066, 0.27000001072883606,
                                    0.6499999761581421]),
    # Outside the support: γ = 0.5, r = 2, atoms [1.5, 2, 2.5] all clip to 1.
    (2.0, 0.5, [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]),
    # γ = 0.9, r = -1.5: atoms [-2.4, -1.5, -0.6]; the first two clip to -1, -0.6 gives
    # 0.6·0.5 to -1 and 0.4·0.5 to 0: [0.2 + 0.3 + 0.3, 0.2, 0].
    (-1.5, 0.9, [0.8, 0.2, 0.0], [0.800000011920929, 0.19999998807907104, 0.0]),
    # A terminal (d = 0, any γ): every atom at r = 0.3, 0.7 of it on 0 and 0.3 on 1.
    (0.3, 0.0, [0.0, 0.7, 0.3], [0.0, 0.7000000476837158, 0.30000001192092896]),
])
def test_categorical_projection_by_hand_and_rlax(reward, discount, expected, rlax_value):
    projected = categorical_projection(reward + discount * SUPPORT, PROBS, SUPPORT)
    np.testing.assert_allclose(projected, expected, atol=1e-6)
    np.testing.assert_allclose(projected, rlax_value, atol=1e-6)


def test_categorical_target_projects_the_softmax_of_the_next_logits():
    logits = jnp.log(PROBS)  # softmax gives PROBS back
    np.testing.assert_allclose(categorical_target(0.5, 0.9, logits, SUPPORT), [0.08, 0.27, 0.65],
                               atol=1e-6)


def test_categorical_loss_and_mean_by_hand():
    # Cross-entropy of target [0, 0.35, 0.65] with logits log [0.2, 0.3, 0.5]:
    # -(0.35 ln 0.3 + 0.65 ln 0.5) = 0.35·1.2039728 + 0.65·0.6931472 = 0.4213905 + 0.4505457
    # = 0.8719362.
    np.testing.assert_allclose(categorical_loss(jnp.log(PROBS), jnp.array([0.0, 0.35, 0.65])),
                               0.8719362, rtol=1e-6)
    # Mean: -0.2 + 0 + 0.5 = 0.3.
    np.testing.assert_allclose(categorical_mean(jnp.log(PROBS), SUPPORT), 0.3, rtol=1e-6)


def test_short_supports_scale_to_their_horizon():
    # γ = 0.9 long on [-10, 10]; γ' = 0.5: scale (1 - 0.9)/(1 - 0.5) = 0.2, so [-2, 0, 2].
    supports = head_supports(-10.0, 10.0, 3, (0.9, 0.5))
    np.testing.assert_allclose(supports, [[-10, 0, 10], [-2, 0, 2]], rtol=1e-6)


def test_quantile_huber_loss_for_two_quantiles_by_hand_and_rlax():
    # τ̂ = [0.25, 0.75]; θ = [0, 1], targets [0.5, 3]. u for θ₀: [0.5, 3], Huber [0.125, 2.5],
    # weight 0.25 each: mean 0.328125. u for θ₁: [-0.5, 2], Huber [0.125, 1.5], weights
    # [|0.75 - 1|, 0.75]: mean (0.03125 + 1.125)/2 = 0.578125. Sum: 0.90625 (rlax: 0.90625).
    tau = quantile_midpoints(2)
    np.testing.assert_allclose(tau, [0.25, 0.75])
    loss = quantile_huber_loss(jnp.array([0.0, 1.0]), jnp.array([0.5, 3.0]), jnp.asarray(tau))
    np.testing.assert_allclose(loss, 0.90625, rtol=1e-6)


def test_quantile_target_discounts_and_stops_at_a_terminal():
    # G + d·θ: 1 + 0.5·[2, 4] = [2, 3]; a terminal (d = 0) is G even for non-finite θ.
    np.testing.assert_allclose(quantile_target(1.0, 0.5, jnp.array([2.0, 4.0])), [2.0, 3.0])
    np.testing.assert_array_equal(quantile_target(1.0, 0.0, jnp.array([jnp.nan, jnp.inf])),
                                  [1.0, 1.0])
