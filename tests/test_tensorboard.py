"""TensorBoard logging: a short run writes one event file per seed with the scalars it promises."""

from __future__ import annotations

import struct
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from conftest import requires

from npvdqn.api import train
from npvdqn.cli import main
from npvdqn.config import Config
from npvdqn.io.tensorboard import TensorBoardLogger

# Skipped only where tensorboardX is absent; installed but broken, the tests fail.
pytestmark = requires("tensorboardX", "tensorboard")

TINY = dict(env="gridworld", algo="npv", seeds=2, steps=1500, learning_starts=500,
            eval_every=500, eval_episodes=2, log_every=250, grid_max_steps=100)


def read_scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of a run folder's event files, parsed from the TFRecord framing:
    u64 length, u32 crc, `length` bytes of an Event proto, u32 crc."""
    from tensorboardX.proto import event_pb2

    scalars = defaultdict(list)
    for path in sorted(run.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        at = 0
        while at < len(data):
            (length,) = struct.unpack("<Q", data[at:at + 8])
            event = event_pb2.Event.FromString(data[at + 12:at + 12 + length])
            at += 12 + length + 4
            for value in event.summary.value:
                if value.HasField("simple_value"):
                    scalars[value.tag].append((event.step, value.simple_value))
    return dict(scalars)


def test_logger_writes_returns_losses_short_rate_and_epsilon(tmp_path):
    config = Config(**TINY)
    logdir = tmp_path / "tb"
    result = train(config, observers=[TensorBoardLogger(logdir, config)])
    assert sorted(p.name for p in logdir.iterdir()) == ["seed_0", "seed_1"]
    for seed in config.seed_list:
        scalars = read_scalars(logdir / f"seed_{seed}")
        assert {"episode/return", "episode/length", "episode/terminated", "episode/short_frac",
                "episode/differ_frac", "eval/return", "eval/length", "loss/long", "loss/short",
                "q_mean/long", "q_mean/short", "target_var/long", "target_var/short",
                "target_var_short_sameq", "policy/short_rate", "policy/short_differ_rate",
                "policy/epsilon"} == set(scalars)
        # The same numbers as the run's own tables.
        episodes = result.episodes[result.episodes["seed"] == seed]
        logged = scalars["episode/return"]
        assert [s for s, _ in logged] == episodes["step"].tolist()
        np.testing.assert_allclose([v for _, v in logged], episodes["return"], rtol=1e-6)
        evals = result.evals[result.evals["seed"] == seed].groupby("step")["return"].mean()
        assert [s for s, _ in scalars["eval/return"]] == [500, 1000, 1500]
        np.testing.assert_allclose([v for _, v in scalars["eval/return"]], evals, rtol=1e-6)
        log = result.train_log[result.train_log["seed"] == seed].set_index("step")
        # Losses start with learning (its first step, 500, ends the 2nd bin); ε falls from 1
        # over the first 750 steps.
        learning_bins = [500, 750, 1000, 1250, 1500]
        assert [s for s, _ in scalars["loss/long"]] == learning_bins
        np.testing.assert_allclose([v for _, v in scalars["loss/short"]],
                                   log.loc[learning_bins, "loss_short"], rtol=1e-5)
        epsilon = dict(scalars["policy/epsilon"])
        assert [*epsilon] == [250, 500, 750, 1000, 1250, 1500]
        np.testing.assert_allclose(epsilon[250], 1.0 - 0.95 * 249 / 750, rtol=1e-6)
        assert epsilon[1000] == pytest.approx(0.05)
        rates = [v for _, v in scalars["policy/short_rate"]]
        assert all(0.0 <= r <= 1.0 for r in rates)


def test_cli_flag_logs_and_default_logs_nothing(tmp_path):
    flags = ["--env", "gridworld", "--steps", "1200", "--learning-starts", "600",
             "--eval-every", "600", "--eval-episodes", "1", "--seeds", "1",
             "--grid-max-steps", "100", "--quiet"]
    assert main(["train", "--out", str(tmp_path / "run"), "--tensorboard",
                 str(tmp_path / "tb"), *flags]) == 0
    assert "loss/long" in read_scalars(tmp_path / "tb" / "seed_0")
    assert main(["train", "--out", str(tmp_path / "plain"), *flags]) == 0
    assert not any(tmp_path.glob("plain/**/events.out.tfevents.*"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain", "run", "tb"]
