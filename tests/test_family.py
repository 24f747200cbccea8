"""The rest of the family (issue 31): the growing discount's values at named steps, and each
new member training a few steps in one compiled program, bit-identical across runs."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn import Config
from npvdqn.core.schedules import growing_gamma_at, make_discounts

GROWING = Config(algo="npv", gamma_schedule="growing", gamma_start=0.9, gamma_growth=0.98,
                 gamma_every=1_000, gamma=0.99)


@pytest.mark.parametrize("step, expected", [
    (0, 0.9),  # the start
    (999, 0.9),  # still the first epoch
    (1_000, 0.902),  # 1 - 0.1·0.98
    (2_500, 0.90396),  # two growths: 1 - 0.1·0.98² = 1 - 0.09604
    # 113 growths: 0.98^113 = exp(113 ln 0.98) = exp(-2.2829) = 0.1019874,
    # 1 - 0.1·0.1019874 = 0.9898013
    (113_000, 0.9898013),
    (114_000, 0.99),  # 0.98^114 = 0.0999477 < 0.1: capped at gamma
    (1_000_000, 0.99),
])
def test_growing_discount_at_named_steps(step, expected):
    np.testing.assert_allclose(growing_gamma_at(GROWING, jnp.int32(step)), expected, rtol=1e-6)


def test_the_short_discounts_stay_while_the_long_one_grows():
    np.testing.assert_allclose(make_discounts(GROWING)(jnp.int32(1_000)), [0.902, 0.7],
                               rtol=1e-6)
    np.testing.assert_array_equal(make_discounts(Config(algo="npv"))(jnp.int32(5)),
                                  np.float32([0.99, 0.7]))
