"""The `npvdqn train` command: files on disk, refusals with exit code 2 and nothing written."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest
from conftest import requires

from npvdqn.cli import main

TINY = ["--steps", "1200", "--learning-starts", "600", "--eval-every", "600",
        "--eval-episodes", "1", "--seeds", "2", "--quiet"]


def test_train_writes_the_run_folder(tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--env", "gridworld", "--algo", "npv", "--gamma-short", "0.8",
                 "--grid-max-steps", "100", "--out", str(out), *TINY]) == 0
    assert {p.name for p in out.iterdir()} == {"config.json", "episodes.csv", "evals.csv",
                                               "train_log.csv", "summary.json", "checkpoint"}
    meta = json.loads((out / "config.json").read_text())
    assert meta["config"]["gamma_short"] == 0.8 and meta["config"]["env"] == "gridworld"
    assert meta["versions"]["jax"] and "git_commit" in meta
    episodes = pd.read_csv(out / "episodes.csv")
    assert set(episodes["seed"]) == {0, 1}
    # Refused without --overwrite, and the folder is untouched.
    before = (out / "episodes.csv").read_bytes()
    assert main(["train", "--out", str(out), *TINY]) == 2
    assert (out / "episodes.csv").read_bytes() == before


def test_train_a_gymnasium_env_with_several_envs_per_seed_then_eval_it(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--env", "gymnasium:CartPole-v1", "--envs-per-seed", "3",
                 "--out", str(out), *TINY]) == 0
    assert (out / "checkpoint" / "state.msgpack").is_file()
    episodes = pd.read_csv(out / "episodes.csv")
    assert set(episodes["seed"]) == {0, 1} and episodes["step"].max() <= 1200
    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith(
        "mean return over 2 episodes: ")


@pytest.mark.parametrize("args", [
    ["--envs-per-seed", "2"],  # the default env is the compiled cartpole
    ["--gamma-short", "0.99"],
    ["--k", "0"],
    ["--steps", "500"],
    ["--batch-size", "20000"],
    ["--env", "mountaincar"],
    ["--rule", "both"],
])
def test_bad_input_exits_2_without_traceback_or_files(tmp_path, args):
    out = tmp_path / "never"
    proc = subprocess.run([sys.executable, "-m", "npvdqn.cli", "train", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("env", ["gymnasium:Pendulum-v1",
                                 pytest.param("gymnax:Pendulum-v1",
                                              marks=requires("gymnax", "gymnax"))])
def test_an_unsupported_space_exits_2_with_one_line(env, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--env", env, "--out", str(out), "--quiet"]) == 2
    message = capsys.readouterr().err.strip()
    assert message.count("\n") == 0 and "Discrete actions and Box observations" in message
    assert not out.exists()
