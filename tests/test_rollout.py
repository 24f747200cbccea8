"""The rollout runner (PPO): a short run learns CartPole; a stopped and resumed run is bit for bit
the whole run; saved agents, eval and render play it; bad PPO inputs are one line with exit
code 2."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

import npvdqn
from npvdqn.cli import main
from npvdqn.config import Config
from npvdqn.io import checkpoint, folders, tables
from npvdqn.runners.rollout import _at_last_transition, _transition_major
from npvdqn.util.cache import enable_compilation_cache

# Two horizons, acting by the `mix` control (the short policy acts on a tenth of the steps),
# PureJaxRL's CartPole settings otherwise: 1 seed, 2 periods of 10,240 transitions (20 updates
# each). Every run of this file is this one program, compiled once (the compilation cache).
RUN = Config(env="cartpole", algo="npv-ppo", acting="mix", mix_p=0.1, seeds=1, steps=20_480,
             eval_every=10_240, checkpoint_every=10_240, eval_episodes=5, log_every=2_048)


@pytest.fixture(scope="module")
def compiled_once(tmp_path_factory):
    """One compilation cache for this file's runs of the same program."""
    enable_compilation_cache(tmp_path_factory.mktemp("jax_cache"))
    yield
    jax.config.update("jax_compilation_cache_dir", None)


@pytest.fixture(scope="module")
def whole(tmp_path_factory, compiled_once):
    out = tmp_path_factory.mktemp("runs") / "whole"
    npvdqn.train(RUN, out=out, checkpoints=True)
    return out


class Stop(Exception):
    pass


def test_records_are_transition_major_and_metrics_at_the_last_transition():
    x = np.arange(12, dtype=np.int32).reshape(3, 1, 4)  # [V=3, S=1, N=4]
    np.testing.assert_array_equal(_transition_major(x), np.arange(12)[None])
    spread = _at_last_transition(2, np.array([[5.0], [7.0]], np.float32))  # [V=2, S=1] -> [1, 4]
    np.testing.assert_array_equal(spread, [[0.0, 5.0, 0.0, 7.0]])


def test_stopped_and_resumed_equals_the_uninterrupted_run(whole, tmp_path):
    stopped = tmp_path / "stopped"

    def stop_after_one(periods_done, output, runners):
        if periods_done == 1:
            raise Stop
    with pytest.raises(Stop):
        npvdqn.train(RUN, out=stopped, checkpoints=True, observers=[stop_after_one])
    assert checkpoint.load(stopped, with_outputs=False).periods_done == 1
    npvdqn.resume(stopped)
    for name in tables.CSV_FILES:
        assert (stopped / name).read_bytes() == (whole / name).read_bytes(), name


def test_the_run_records_its_selector_and_updates(whole):
    run = folders.read_run(whole)
    # 20,480 transitions of 4 envs: 5,120 vector steps, an update every 128: 40.
    assert run.train_log["updates"].sum() == 40
    assert {"loss_long", "loss_short", "target_var_short", "policy_loss", "entropy"} <= set(
        run.train_log.columns)
    assert run.train_log["epsilon"].isna().all()
    assert 0.08 < run.summary["short_frac"] < 0.12  # mix_p = 0.1
    assert 0.0 < run.summary["short_differ_frac"] < run.summary["short_frac"]


def test_a_short_run_learns_cartpole(whole):
    # 40 updates: the greedy policy balances well past a random one's ~22 steps.
    assert folders.read_run(whole).summary["final_eval_return_mean"] >= 100


def test_saved_agent_eval_and_render_play_it(whole, tmp_path, capsys):
    policy = npvdqn.load_agent(whole)
    assert policy(np.array([0.01, -0.02, 0.03, 0.0], np.float32)) in (0, 1)
    assert main(["eval", str(whole), "--episodes", "2"]) == 0
    assert "mean return over 2 episodes" in capsys.readouterr().out
    assert main(["render", str(whole), "--out", str(tmp_path / "a.gif")]) == 0
    assert (tmp_path / "a.gif").stat().st_size > 0


@pytest.mark.parametrize("flags, field", [
    (["--algo", "ppo", "--ppo-minibatches", "3"], "ppo_minibatches=3"),
    (["--algo", "ppo", "--env", "gymnasium:CartPole-v1"], "env='gymnasium:CartPole-v1'"),
    (["--algo", "ppo", "--lr", "0.001"], "lr=0.001"),
    (["--algo", "ppo", "--buffer-size", "500"], "buffer_size=500"),
    (["--algo", "ppo", "--gamma-short", "0.5"], "gamma_short='0.5'"),  # the CLI's check
    (["--algo", "npv-ppo", "--acting", "hyperbolic"], "acting='hyperbolic'"),
    (["--algo", "ppo", "--eval-every", "5001", "--steps", "50010"], "eval_every=5001"),
    (["--algo", "dqn", "--ppo-epochs", "2"], "ppo_epochs=2"),
    (["--algo", "npv-ppo", "--ambiguity", "gap"], "ambiguity='gap'"),
])
def test_bad_ppo_input_is_one_line_and_exit_2(flags, field, tmp_path, capsys):
    assert main(["train", *flags, "--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"invalid {field}" in err, err
    assert not (tmp_path / "x").exists()


def test_truncation_is_termination_reaches_the_rollout_learner(tmp_path):
    """Every gridworld episode is cut by its 3-step limit: with `truncation_is_termination`
    the critic's targets stop at the limit (no γ·V(s')), so the logged value loss and mean
    value differ from the default run's, where GAE bootstraps through the limit."""
    small = Config(env="gridworld", algo="ppo", grid_max_steps=3, ppo_hidden=(8,), seeds=1,
                   ppo_num_envs=2, ppo_num_steps=8, ppo_epochs=1, ppo_minibatches=1,
                   steps=32, eval_every=32, log_every=32, eval_episodes=1)
    logs = [npvdqn.train(dataclasses.replace(small, truncation_is_termination=cut),
                         out=tmp_path / str(cut)).train_log for cut in (False, True)]
    assert logs[0]["updates"].tolist() == logs[1]["updates"].tolist()
    assert not np.allclose(logs[0]["loss_long"], logs[1]["loss_long"])
