"""Sizes checked before compiling (npvdqn.runners.sizes), seed keys in linear time, the last seed in
int32."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn.cli import main
from npvdqn.config import INT32_MAX, Config, ConfigError
from npvdqn.runners import make_runner
from npvdqn.runners.base import seed_keys
from npvdqn.runners.sizes import _nbytes, check_fits, estimate


def _stacked(config: Config) -> jax.Array:
    """The keys as they were built before (one key per seed, stacked)."""
    return jnp.stack([jax.random.key(s) for s in config.seed_list])


@pytest.mark.parametrize("seed, seeds", [(0, 300), (123_456, 7), (INT32_MAX - 5, 6)])
def test_seed_keys_are_the_stacked_ones_bit_for_bit(seed, seeds):
    config = Config(seed=seed, seeds=seeds)
    new, old = seed_keys(config), _stacked(config)
    assert jax.random.key_impl(new) == jax.random.key_impl(old)
    np.testing.assert_array_equal(jax.random.key_data(new), jax.random.key_data(old))


def test_seed_keys_take_linear_time():
    start = time.perf_counter()
    keys = jax.block_until_ready(seed_keys(Config(seeds=20_000)))  # stacked: many minutes
    assert keys.shape == (20_000,) and time.perf_counter() - start < 10


def test_the_last_seed_is_range_checked():
    Config(seed=INT32_MAX, seeds=1)
    with pytest.raises(ConfigError, match=r"invalid seeds=2: must be <= 1 with seed="):
        Config(seed=INT32_MAX, seeds=2)


@pytest.mark.parametrize("env, algo", [("cartpole", "dqn"), ("gridworld", "npv")])
def test_the_estimate_is_the_runs_own_arrays(env, algo):
    """State: the bytes of the init's arrays; outputs: those of every period's output."""
    config = Config(env=env, algo=algo, seeds=3, steps=2000, eval_every=500,
                    learning_starts=500)
    parts = estimate(config)
    state, period = make_runner(config).templates()
    assert parts["replay"] + parts["networks"] + parts["other"] == _nbytes(state)
    per_period = _nbytes((period.steps, period.metrics))
    assert parts["outputs"] == per_period * config.num_evals


def test_a_run_that_cannot_fit_is_refused_naming_the_field():
    config = Config(env="cartpole", seeds=10)
    need = sum(estimate(config).values())
    assert check_fits(config, (need, "test memory"))  # fits exactly
    with pytest.raises(ConfigError, match=r"invalid seeds=10: .* at most 4 seeds of these"):
        check_fits(config, (need // 2 - 1, "test memory"))
    with pytest.raises(ConfigError, match=r"invalid hidden=\(100000, 100000\): the run needs"):
        check_fits(Config(env="cartpole", seeds=1, hidden=(100_000, 100_000)),
                   (10**11, "test memory"))


def test_huge_networks_are_one_line_at_once(tmp_path, capsys):
    start = time.perf_counter()
    out = tmp_path / "run"
    assert main(["train", "--hidden", "100000", "100000", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "invalid hidden=(100000, 100000): the run needs" in err
    assert time.perf_counter() - start < 30 and not out.exists()
    assert list(tmp_path.iterdir()) == []
