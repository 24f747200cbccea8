"""The `npvdqn train` command: files on disk, refusals with exit code 2 and nothing written."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from conftest import requires

import npvdqn
from npvdqn import api
from npvdqn.cli import main

TINY = ["--steps", "1200", "--learning-starts", "600", "--eval-every", "600",
        "--eval-episodes", "1", "--seeds", "2", "--quiet"]


def test_train_writes_the_run_folder(tmp_path, monkeypatch):
    out = tmp_path / "run"
    # The provenance is the one taken as the training starts, not after it (a checkout that
    # moves during a long run must not rename the code that ran).
    made = {"versions": {"jax": "0.10.2"}}
    monkeypatch.setattr(api, "provenance", lambda: {**made, "git_commit": "at-start"})
    monkeypatch.setattr("npvdqn.io.summary.provenance",
                        lambda: {**made, "git_commit": "at-the-end"})
    assert main(["train", "--env", "gridworld", "--algo", "npv", "--gamma-short", "0.8",
                 "--grid-max-steps", "100", "--out", str(out), *TINY]) == 0
    assert {p.name for p in out.iterdir()} == {"config.json", "episodes.csv", "evals.csv",
                                               "train_log.csv", "summary.json", "checkpoint"}
    meta = json.loads((out / "config.json").read_text())
    assert meta["config"]["gamma_short"] == [0.8] and meta["config"]["env"] == "gridworld"
    assert meta["versions"]["jax"] and meta["git_commit"] == "at-start"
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
    ["--buffer-size", "1000000000000"],  # beyond the compiled program's int32
    ["--on-divergence", "ignore"],
])
def test_bad_input_exits_2_without_traceback_or_files(tmp_path, args):
    out = tmp_path / "never"
    proc = subprocess.run([sys.executable, "-m", "npvdqn.cli", "train", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize(("args", "line"), [
    # --steps 0 named eval_every=0 (the short-run rule set --eval-every 0 for it)
    (["--steps", "0"], "invalid steps=0: must be an integer >= 1001 (learning_starts + 1)"),
    # numbers the parser cannot read were its 14-line box
    (["--steps", "1e12"], "invalid --steps='1e12': must be an integer, written in digits"),
    (["--seeds=1.5"], "invalid --seeds='1.5': must be an integer, written in digits"),
    (["--lr", "abc"], "invalid --lr='abc': must be a number"),
])
def test_bad_input_is_one_line_naming_the_flag_as_typed(tmp_path, capsys, args, line):
    out = tmp_path / "never"
    assert main(["train", *args, "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"npvdqn: error: {line}"]
    assert not out.exists()


@pytest.mark.parametrize("env", ["gymnasium:Taxi-v3", "toytext:Taxi-v3"])
def test_an_env_gymnasium_refuses_is_one_line_without_its_warning(tmp_path, env):
    """Gymnasium warned that Taxi-v3 is out of date before the error (a process of its own:
    pytest would catch the warning itself)."""
    out = tmp_path / "never"
    proc = subprocess.run([sys.executable, "-m", "npvdqn.cli", "train", "--env", env, "--out",
                           str(out)], capture_output=True, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"npvdqn: error: invalid env='{env}': ")
    assert "Environment version v3 for `Taxi` is deprecated. Please use `Taxi-v4`" in lines[0]
    assert not out.exists()


def test_the_numbers_of_every_command_are_read_before_the_parser():
    """Each command's int and float flags, its Config's included, are checked as typed."""
    from npvdqn.cli import COMMANDS, _number_flags

    train = _number_flags(COMMANDS["train"])
    assert (train["--steps"], train["--lr"], train["--workers"]) == (int, float, int)
    assert "--overwrite" not in train and "--env" not in train
    assert _number_flags(COMMANDS["eval"]) == {"--episodes": int, "--seed": int,
                                               "--seed-index": int}


@pytest.mark.parametrize(("algo", "with_heads"), [("dqn", "npv"), ("ppo", "npv-ppo"),
                                                ("pqn", "npv-pqn")])
def test_short_discounts_beside_an_algo_without_short_heads_are_refused(tmp_path, capsys, algo,
                                                                        with_heads):
    # --gamma-short 0.7 is the field's default: without this check it would train one head.
    out = tmp_path / "never"
    assert main(["train", "--algo", algo, "--gamma-short", "0.7", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"npvdqn: error: invalid gamma_short='0.7': names short-horizon heads, which "
                   f"algo={algo} has none of: use --algo {with_heads}"]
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


@pytest.mark.parametrize(("cwd", "out"), [("work", "."), ("work/inner", ".."),
                                          ("work", "/")])
def test_the_working_folder_or_one_above_it_is_refused_and_untouched(tmp_path, monkeypatch,
                                                                      capsys, cwd, out):
    here = tmp_path / cwd
    here.mkdir(parents=True)
    (here / "keep.txt").write_text("mine")
    monkeypatch.chdir(here)
    # Never with --overwrite for "/": before this was refused, that would have emptied it.
    overwrite = ["--overwrite"] if out != "/" else []
    assert main(["train", "--out", out, *overwrite, *TINY]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the working folder or a folder above it" in err
    assert (here / "keep.txt").read_text() == "mine"


def test_an_unwritable_out_is_refused_before_compiling(monkeypatch, capsys):
    """/sys refuses new files even to root (sysfs), as a read-only file system does."""
    def never(*args, **kwargs):
        raise AssertionError("the run was built before its folder was checked")

    monkeypatch.setattr(api, "make_runner", never)
    assert main(["train", "--out", "/sys/npvdqn-run", *TINY]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot write in /sys" in err


DIVERGING = ["--env", "cartpole", "--seeds", "2", "--seed", "3", "--steps", "2000",
             "--eval-every", "1000", "--learning-starts", "200", "--eval-episodes", "1",
             "--loss", "mse", "--quiet"]


def test_a_non_finite_loss_stops_the_run_naming_seed_step_and_metric(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", *DIVERGING, "--lr", "1e8", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("npvdqn: error: training diverged, seed ")
    seed, step, metric = re.search(r"seed (\d+) at step ([\d,]+): (\w+) = ", err).groups()
    assert int(seed) in (3, 4) and 200 < int(step.replace(",", "")) <= 2000
    assert metric.split("_")[0] in ("loss", "q", "target")
    assert not (out / "summary.json").exists()


def test_on_divergence_warn_finishes_the_run_and_records_it(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "npvdqn.cli", "train", *DIVERGING, "--lr",
                           "1e8", "--on-divergence", "warn", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    warning = [line for line in proc.stderr.splitlines() if "diverged" in line]
    assert len(warning) == 1 and warning[0].startswith("npvdqn: warning: training diverged")
    summary = json.loads((out / "summary.json").read_text())
    divergence = summary["divergence"]
    assert summary["large_values"] is None or np.isfinite(summary["large_values"]["value"])
    assert divergence["seed"] in (3, 4) and 200 < divergence["step"] <= 2000
    assert divergence["metric"] in warning[0] and f"{divergence['step']:,}" in warning[0]
    log = pd.read_csv(out / "train_log.csv")
    column = divergence["metric"]
    assert not np.isfinite(log.loc[log["seed"] == divergence["seed"], column]).all()


def test_very_large_finite_values_are_flagged_in_the_summary(tmp_path):
    out = tmp_path / "run"
    assert main(["train", *DIVERGING, "--lr", "1e3", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    large = summary["large_values"]
    assert summary["divergence"] is None and large is not None
    limit = summary["large_value_limits"][large["metric"].rsplit("_", 1)[0]]
    assert np.isfinite(large["value"]) and abs(large["value"]) > limit in (1e6, 1e12)


def test_a_first_short_run_evaluates_once_at_the_end(tmp_path, capsys):
    """--steps below the default eval_every (5,000), without --eval-every: not refused."""
    out = tmp_path / "run"
    assert main(["train", "--env", "gridworld", "--steps", "1500", "--learning-starts", "600",
                 "--eval-episodes", "1", "--seeds", "1", "--grid-max-steps", "100", "--quiet",
                 "--out", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["npvdqn: --steps 1,500 is below the default --eval-every 5,000: one "
                   "evaluation, at the end (give --eval-every for more)"]
    assert pd.read_csv(out / "evals.csv")["step"].unique().tolist() == [1500]


def test_a_short_run_refused_for_another_reason_says_only_that(tmp_path, capsys):
    """--steps 1000 is below the default learning_starts: its error line alone, not the
    short-run line before it."""
    out = tmp_path / "run"
    assert main(["train", "--steps", "1000", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "npvdqn: error: invalid steps=1000: must be an integer >= 1001 (learning_starts + 1)"]
    assert not out.exists()


@pytest.mark.parametrize("quiet", [True, False])
def test_the_summary_line_is_printed_with_or_without_the_bar(tmp_path, capsys, quiet):
    """--quiet drops the progress bar only; off a terminal the bar is one whole line, not cut
    at 80 columns with "…"."""
    out = tmp_path / "run"
    args = ["train", "--env", "gridworld", *TINY[:-1], "--grid-max-steps", "100", "--out",
            str(out)]
    assert main(args + (["--quiet"] if quiet else [])) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed[-1].startswith("npv on gridworld, 2 seeds x 1,200 steps: final greedy return")
    assert printed[-1].endswith(f"-> {out}")
    bar = [line for line in printed if "steps/s" in line and "recent return" in line]
    assert bar == [] if quiet else len(bar) == 1 and "…" not in bar[0]


def test_make_train_on_a_gymnasium_env_says_why_not():
    config = npvdqn.Config(env="gymnasium:CartPole-v1")
    with pytest.raises(npvdqn.ConfigError) as error:
        npvdqn.make_train(config)
    message = str(error.value)
    assert "steps on the host" in message and "npvdqn.train" in message
    assert "gymnasium:ID" not in message  # not offered as allowed while refused


def test_reproduce_help_names_the_default_of_only(capsys):
    with pytest.raises(SystemExit):
        main(["reproduce", "--help"])
    assert "(default: )" not in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "hidden", "extras"), [
    (["study", "--quick"], "ray", "sweep,gymnax"),
    (["study", "--quick"], "gymnax", "sweep,gymnax"),
    (["sweep", "sweep.toml"], "ray", "sweep"),
])
def test_a_command_whose_extra_is_missing_says_which_in_one_line(argv, hidden, extras, tmp_path,
                                                                 capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, hidden, None)  # find_spec: not installed
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("npvdqn: error:")
    assert f"needs {hidden}" in err and f"pip install -e '.[{extras}]'" in err
    assert not out.exists()
