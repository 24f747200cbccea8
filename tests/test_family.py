"""The rest of the family (issue 31): the growing discount's values at named steps, the bad
inputs refused in one line, `--preset` expanding into the config, and every member at once
stopped and resumed bit for bit."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn import Config
from npvdqn.api import resume, train
from npvdqn.cli import COMMANDS, _preset, main
from npvdqn.config import PRESETS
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


@pytest.mark.parametrize(("args", "field"), [
    (["--distributional", "c51", "--atoms", "1"], "atoms"),
    (["--distributional", "c51", "--v-min", "5", "--v-max", "5"], "v_max"),
    (["--distributional", "qr", "--quantiles", "0"], "quantiles"),
    (["--distributional", "c51", "--loss", "huber"], "loss"),
    (["--preset", "rainbow2"], "preset"),
    (["--gamma-schedule", "growing", "--gamma-start", "0.995"], "gamma_start"),
])
def test_bad_family_input_is_one_line_and_exit_2(args, field, tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["train", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"invalid {field}=" in err, err
    assert not out.exists()


def test_a_preset_expands_into_the_config_and_flags_beside_it_override_it():
    argv, commands = _preset(["train", "--preset", "rainbow", "--algo", "npv",
                              "--gamma-short", "0.7", "--lr", "2.5e-4"])
    assert argv == ["train", "--algo", "npv", "--gamma-short", "0.7", "--lr", "2.5e-4"]
    config = commands["train"].keywords["config"]  # the defaults the flags then override
    assert (config.distributional, config.double_q, config.dueling, config.per,
            config.n_step, config.noisy, config.eps_start) == ("c51", True, True, True, 3,
                                                               True, 0.0)
    assert _preset(["train", "--steps", "5000"])[1] is COMMANDS


class Stop(Exception):
    pass


def test_rainbow_with_npvs_heads_and_a_growing_discount_stopped_and_resumed_is_the_whole_run(
        tmp_path):
    # Every new member at once (C51, noisy, Double, Dueling, PER, 3-step, the growing
    # discount) on two heads of a shared trunk: finite, and a run stopped after its first
    # period and resumed from its checkpoint writes the uninterrupted run's bytes (the noise
    # is drawn from the run's keys, the discount from the step count the checkpoint keeps).
    config = dataclasses.replace(
        Config(env="cartpole", algo="npv", **PRESETS["rainbow"]), layout="shared",
        hidden=(8,), atoms=5, v_min=-20.0, v_max=20.0, seeds=2, steps=300, eval_every=150,
        checkpoint_every=150, eval_episodes=1, learning_starts=100, batch_size=16,
        buffer_size=200, gamma_schedule="growing", gamma_every=50)
    first = train(config, out=tmp_path / "whole")

    def stop_after_one(periods_done, output, runners):
        if periods_done == 1:
            raise Stop
    with pytest.raises(Stop):
        train(config, out=tmp_path / "stopped", checkpoints=True, observers=[stop_after_one])
    resume(tmp_path / "stopped")
    for name in ("episodes.csv", "train_log.csv", "evals.csv"):
        assert ((tmp_path / "whole" / name).read_bytes()
                == (tmp_path / "stopped" / name).read_bytes()), name
    assert np.isfinite(first.summary["final_eval_return_mean"])
    assert first.summary["divergence"] is None
