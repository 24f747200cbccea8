"""Saved agents: checkpoint round trips, atomic writes, kill and resume, eval, render, policy."""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import time

import gymnasium
import jax
import numpy as np
import pytest
from PIL import Image

import npvdqn
from npvdqn.cli import main
from npvdqn.config import Config, ConfigError
from npvdqn.io import checkpoint, tables
from npvdqn.runners import host, make_runner
from npvdqn.runners.compiled import make_trainer, seed_keys

# Gridworld, 2 seeds, 10 periods of 500 steps: long enough after the first checkpoint (step
# 1,000) for the kill to land mid-run, short enough to train in seconds once compiled.
RUN = ["--env", "gridworld", "--seeds", "2", "--steps", "5000", "--eval-every", "500",
       "--learning-starts", "200", "--eval-episodes", "2", "--grid-max-steps", "200",
       "--checkpoint-every", "1000", "--workers", "1", "--quiet"]
COMPARED = tables.CSV_FILES
CARTPOLE = Config(env="cartpole", seeds=2, steps=2000, eval_every=1000, learning_starts=200)


def raw_leaves(tree) -> list[np.ndarray]:
    """Every leaf as numpy, PRNG keys as their key data (to compare them bit for bit)."""
    def raw(x):
        return jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype,
                                                               jax.dtypes.prng_key) else x
    return [np.asarray(x) for x in jax.tree.leaves(jax.tree.map(raw, tree))]


def assert_identical(a, b) -> None:
    left, right = raw_leaves(a), raw_leaves(b)
    assert len(left) == len(right)
    for x, y in zip(left, right, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert np.array_equal(x, y)


@pytest.fixture(scope="module")
def cache_env(tmp_path_factory):
    """A compilation cache shared by the in-process runs and the subprocess."""
    cache = tmp_path_factory.mktemp("jax_cache")
    old = os.environ.get("NPVDQN_JAX_CACHE")
    os.environ["NPVDQN_JAX_CACHE"] = str(cache)
    yield {**os.environ, "NPVDQN_JAX_CACHE": str(cache)}
    if old is None:
        os.environ.pop("NPVDQN_JAX_CACHE", None)
    else:
        os.environ["NPVDQN_JAX_CACHE"] = old


def npvdqn_cli(args: list[str], env: dict, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "npvdqn.cli", *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, **kwargs)


def finish(proc: subprocess.Popen) -> None:
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()[-2000:]


def train_and_kill_after_the_first_checkpoint(flags: list[str], out, env, *, saved_in=None
                                              ) -> checkpoint.Checkpoint:
    """`npvdqn train FLAGS --out OUT` in a real process, SIGKILLed as soon as its first
    checkpoint is on disk (in `saved_in`, default OUT); that checkpoint, without outputs."""
    saved_in = out if saved_in is None else saved_in
    state = saved_in / "checkpoint" / checkpoint.STATE_FILE
    proc = npvdqn_cli(["train", *flags, "--out", str(out)], env)
    deadline = time.monotonic() + 120
    while not state.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    return checkpoint.load(saved_in, with_outputs=False)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, cache_env):
    """An uninterrupted gridworld run trained by `npvdqn train` (with its final checkpoint).

    Every training run of this file is a one-process `python -m npvdqn.cli` (a resumed run is
    one process), so that all of them share one compiled program in the compilation cache.
    """
    out = tmp_path_factory.mktemp("runs") / "whole"
    finish(npvdqn_cli(["train", *RUN, "--out", str(out)], cache_env))
    return out


@pytest.fixture(scope="module")
def cartpole_checkpoint(tmp_path_factory):
    """A freshly initialised cartpole state saved as a checkpoint (no training needed)."""
    out = tmp_path_factory.mktemp("runs") / "cartpole"
    runners = jax.jit(make_trainer(CARTPOLE).init)(seed_keys(CARTPOLE))
    checkpoint.save(out / "checkpoint",
                    checkpoint.Checkpoint(CARTPOLE, 0, runners, []))
    return out, runners


def test_round_trip_is_bit_identical_including_keys(finished_run, cartpole_checkpoint, tmp_path):
    out, runners = cartpole_checkpoint
    loaded = checkpoint.load(out)
    assert loaded.config == CARTPOLE and loaded.periods_done == 0 and loaded.outputs == []
    assert jax.dtypes.issubdtype(loaded.runners.learner.key.dtype, jax.dtypes.prng_key)
    assert_identical(loaded.runners, runners)
    # A real mid-training state with its period outputs: load, save again, load again.
    trained = checkpoint.load(finished_run)
    assert trained.periods_done == 10 and len(trained.outputs) == 10
    again = checkpoint.load(checkpoint.save(tmp_path / "again", trained))
    assert_identical(again.runners, trained.runners)
    assert_identical(again.outputs, trained.outputs)


def test_a_crash_mid_write_keeps_the_previous_checkpoint(cartpole_checkpoint, tmp_path,
                                                         monkeypatch):
    _, runners = cartpole_checkpoint
    folder = tmp_path / "checkpoint"
    path = folder / checkpoint.STATE_FILE
    checkpoint.save(folder, checkpoint.Checkpoint(CARTPOLE, 0, runners, []))
    before = path.read_bytes()

    def crash(src, dst):
        raise OSError("simulated crash before the rename")

    monkeypatch.setattr(checkpoint.os, "replace", crash)
    later = dataclasses.replace(CARTPOLE, seed=1)
    with pytest.raises(OSError, match="simulated crash"):
        checkpoint.save(folder, checkpoint.Checkpoint(later, 0, runners, []))
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in path.parent.iterdir()] == [checkpoint.STATE_FILE]  # no temp left
    assert checkpoint.load(path).config == CARTPOLE


def test_a_resume_builds_the_run_s_trainer_once(cartpole_checkpoint, tmp_path, monkeypatch):
    """The checkpoint's templates, the memory check and the run share the runner's trainer
    (it was built three times per resume: sizes.py, and twice in compiled.py)."""
    from npvdqn import api
    from npvdqn.errors import Interrupted
    from npvdqn.runners import compiled

    built = []

    def counted(config):
        built.append(config)
        return make_trainer(config)

    def stop(done, output, runners):
        raise KeyboardInterrupt

    monkeypatch.setattr(compiled, "make_trainer", counted)
    out = tmp_path / "cartpole"
    shutil.copytree(cartpole_checkpoint[0], out)
    with pytest.raises(Interrupted):
        api.resume(out, observers=[stop])  # stopped after its first period, once compiled
    assert built == [CARTPOLE]


def test_killed_and_resumed_run_equals_the_uninterrupted_one(finished_run, cache_env,
                                                             tmp_path):
    out = tmp_path / "killed"
    saved = train_and_kill_after_the_first_checkpoint(RUN, out, cache_env)
    assert 0 < saved.periods_done < saved.config.num_evals  # killed mid-run
    assert not (out / "episodes.csv").exists()

    finish(npvdqn_cli(["train", "--resume", str(out)], cache_env))
    for name in COMPARED:
        assert (out / name).read_bytes() == (finished_run / name).read_bytes(), name
    assert checkpoint.load(out, with_outputs=False).periods_done == saved.config.num_evals


# A real `npvdqn train` that SIGKILLs itself at one exact moment of its run (module functions
# are looked up when called, so replacing them here reaches the Checkpointer and write_run).
KILL_ITSELF_AT = """
import os, signal, sys
from npvdqn.io import checkpoint, folders
from npvdqn.cli import main

def die(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGKILL)

point, saves = sys.argv[1], []
if point == "the first checkpoint":
    checkpoint.save = die
elif point == "the second state file":
    write = checkpoint.write_atomic
    def write_or_die(path, data):
        saves.append(path.name)
        if saves.count(checkpoint.STATE_FILE) == 2:
            die()
        return write(path, data)
    checkpoint.write_atomic = write_or_die
elif point == "the swap":
    swap = folders.swap_in
    def swap_then_die(new, out):
        swap(new, out)
        die()
    folders.swap_in = swap_then_die
sys.exit(main(sys.argv[2:]))
"""


def train_and_kill_itself(point: str, args: list[str], env: dict) -> None:
    proc = subprocess.run([sys.executable, "-c", KILL_ITSELF_AT, point, "train", *args],
                          env=env, capture_output=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]


def files_of(run) -> dict[str, bytes]:
    """Every file of a run folder, by path relative to it."""
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def finished_seed_7(tmp_path_factory, cache_env):
    """The uninterrupted seed-7 run that the killed --overwrite runs are resumed into."""
    out = tmp_path_factory.mktemp("runs") / "seed7"
    finish(npvdqn_cli(["train", *RUN, "--seed", "7", "--out", str(out)], cache_env))
    return out


@pytest.mark.parametrize("point", ["the first checkpoint", "the second state file", "the swap",
                                   "a polled moment after the first checkpoint"])
def test_a_killed_overwrite_leaves_the_old_run_whole_or_the_new_one_resumable(
        finished_run, finished_seed_7, cache_env, tmp_path, point):
    """Killed at any moment, `--seed 7 --overwrite` leaves the old run whole in OUT (and
    perhaps a resumable new one beside it, finished by `--resume OUT`), or the new run whole:
    never the old files with the new checkpoint."""
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    old = files_of(out)
    args = [*RUN, "--seed", "7", "--overwrite", "--out", str(out)]
    if point.startswith("a polled moment"):
        train_and_kill_after_the_first_checkpoint(args[:-2], out, cache_env,
                                                  saved_in=npvdqn.io.folders.staging_folder(out))
    else:
        train_and_kill_itself(point, args, cache_env)
    if point == "the swap":  # killed after the new run was swapped in
        for name in COMPARED:
            assert (out / name).read_bytes() == (finished_seed_7 / name).read_bytes(), name
        assert npvdqn.read_run(out).config.seed == 7
        assert checkpoint.load(out, with_outputs=False).config.seed == 7
        assert main(["train", "--resume", str(out)]) == 2  # finished; the debris is removed
        assert not npvdqn.io.folders.staging_folder(out).exists()
        return
    assert files_of(out) == old  # the old run, whole, checkpoint included
    resumable = point != "the first checkpoint"
    assert npvdqn.io.folders.staging_folder(out).exists() == resumable
    proc = npvdqn_cli(["train", "--resume", str(out)], cache_env)
    _, err = proc.communicate(timeout=300)
    if not resumable:
        assert proc.returncode == 2 and b"the run is finished" in err  # the old one is
        assert files_of(out) == old
        return
    assert proc.returncode == 0, err.decode()[-2000:]
    for name in COMPARED:
        assert (out / name).read_bytes() == (finished_seed_7 / name).read_bytes(), name
    assert checkpoint.load(out, with_outputs=False).config.seed == 7
    assert not npvdqn.io.folders.staging_folder(out).exists()


def test_resume_given_the_checkpoint_folder_writes_the_run_folder(finished_run, cache_env,
                                                                  tmp_path):
    out = tmp_path / "killed"
    train_and_kill_after_the_first_checkpoint(RUN, out, cache_env)
    finish(npvdqn_cli(["train", "--resume", str(out / "checkpoint")], cache_env))
    for name in COMPARED:
        assert (out / name).read_bytes() == (finished_run / name).read_bytes(), name
    assert sorted(p.name for p in (out / "checkpoint").iterdir()) == [
        checkpoint.PERIODS_DIR, checkpoint.STATE_FILE]
    assert len(list((out / "checkpoint" / checkpoint.PERIODS_DIR).iterdir())) == 10


# A real `npvdqn train` that presses Ctrl-C on itself (SIGINT to its whole process group, as a
# terminal does: the parent and its workers; or SIGTERM, as `timeout` does) as soon as its first
# checkpoint has been saved, so the moment does not depend on how fast the machine is.
INTERRUPT_ITSELF = """
import os, signal, sys
stop = getattr(signal, sys.argv.pop(1))
# As in a terminal: Ctrl-C raises KeyboardInterrupt. (A shell that starts pytest in the
# background without job control makes its children ignore SIGINT; undo that here.)
signal.signal(signal.SIGINT, signal.default_int_handler)
from npvdqn.io import checkpoint
from npvdqn.cli import main

observe = checkpoint.Checkpointer.__call__
def observe_then_interrupt(self, periods_done, output, runners):
    observe(self, periods_done, output, runners)
    if self.saved:
        os.killpg(os.getpgid(0), stop)
checkpoint.Checkpointer.__call__ = observe_then_interrupt
sys.exit(main(sys.argv[1:]))
"""


def train_and_interrupt_itself(args: list[str], env: dict, stop: str = "SIGINT"
                               ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", INTERRUPT_ITSELF, stop, "train", *args],
                          env=env, capture_output=True, timeout=300, start_new_session=True)


@pytest.mark.parametrize("stop, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_ctrl_c_or_sigterm_says_how_to_resume_in_one_line(finished_run, cache_env, tmp_path,
                                                             stop, code):
    """SIGTERM (`timeout`, a scheduler) is Ctrl-C too, but for its exit code, 128 + 15."""
    out = tmp_path / "interrupted"
    proc = train_and_interrupt_itself([*RUN, "--out", str(out)], cache_env, stop)
    err = proc.stderr
    assert proc.returncode == code, err.decode()[-2000:]
    lines = err.decode().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("npvdqn: interrupted at step "), lines
    assert f"resume with `npvdqn train --resume {out}`" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["interrupted"]  # the lock released
    finish(npvdqn_cli(["train", "--resume", str(out)], cache_env))
    for name in COMPARED:
        assert (out / name).read_bytes() == (finished_run / name).read_bytes(), name


def test_ctrl_c_with_two_workers_prints_one_line_and_no_traceback(cache_env, tmp_path):
    """Ctrl-C in a terminal reaches the whole process group: the parent and its workers."""
    out = tmp_path / "interrupted"
    flags = [f for f in RUN if f not in ("--workers", "1")] + ["--workers", "2"]
    proc = train_and_interrupt_itself([*flags, "--out", str(out)], cache_env)
    err = proc.stderr
    assert proc.returncode == 130, err.decode()[-2000:]
    assert "Traceback" not in err.decode()
    lines = err.decode().strip().splitlines()
    assert len(lines) == 1 and "resume with `npvdqn train --resume" in lines[0], lines


def test_eval_prints_one_return_per_episode_and_the_mean(finished_run, capsys):
    assert main(["eval", str(finished_run), "--episodes", "3", "--seed", "4"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    episodes = [line for line in lines if line.startswith("episode ")]
    assert len(episodes) == 3
    returns = [float(line.split("return ")[1].split()[0]) for line in episodes]
    assert lines[-1] == f"mean return over 3 episodes: {np.mean(returns):.2f}"
    assert all(-200 * 6 <= r <= 0 for r in returns)  # 200 steps, each at most 6 * sqrt(2) away


@pytest.mark.parametrize("which", ["gridworld", "cartpole"])
def test_render_writes_an_animated_gif(finished_run, cartpole_checkpoint, tmp_path, which):
    run = finished_run if which == "gridworld" else cartpole_checkpoint[0]
    gif = tmp_path / f"{which}.gif"
    assert main(["render", str(run), "--out", str(gif), "--seed-index", "1"]) == 0
    assert gif.read_bytes()[:6] == b"GIF89a"
    with Image.open(gif) as image:
        assert image.format == "GIF" and 3 <= image.n_frames <= 300
        assert image.size[0] <= 400 and image.size[1] <= 400


def test_load_agent_returns_valid_actions(finished_run, cartpole_checkpoint):
    grid = npvdqn.load_agent(finished_run, seed_index=1)
    obs = np.array([0.0, 0.0, -1.0, 1.0], np.float32)  # agent at the origin, goal top-left
    action = grid(obs)
    assert isinstance(action, int) and 0 <= action < 4
    assert grid(obs) == action == grid(obs, key=jax.random.key(0))  # fixed key: deterministic
    batch = grid(np.tile(obs, (5, 1)))
    assert batch.shape == (5,) and ((batch >= 0) & (batch < 4)).all()
    pole = npvdqn.load_agent(cartpole_checkpoint[0])
    assert pole(np.array([0.01, -0.02, 0.03, 0.0], np.float32)) in (0, 1)
    with pytest.raises(ValueError, match="expected"):
        pole(np.zeros(3))


def test_checkpoint_every_must_be_a_multiple_of_eval_every():
    assert Config(eval_every=500, checkpoint_every=1500, steps=3000).checkpoint_every == 1500
    with pytest.raises(ConfigError, match="checkpoint_every"):
        Config(eval_every=500, checkpoint_every=700, steps=3000)


def test_bad_input_exits_2_with_one_line(finished_run, tmp_path, capsys):
    damaged = tmp_path / "damaged" / "checkpoint"
    damaged.mkdir(parents=True)
    (damaged / checkpoint.STATE_FILE).write_bytes(b"not msgpack at all")
    folder_gif = tmp_path / "frames.gif"
    folder_gif.mkdir()
    cases = [
        ["eval", str(tmp_path / "missing")],
        ["eval", str(tmp_path)],  # a folder without a checkpoint
        ["eval", str(damaged.parent)],
        ["eval", str(finished_run), "--seed-index", "2"],
        ["eval", str(finished_run), "--episodes", "0"],
        ["render", str(finished_run), "--out", str(tmp_path / "x.png")],
        ["render", str(finished_run), "--out", str(folder_gif)],  # an existing folder
        ["render", str(finished_run), "--out", "/sys/npvdqn.gif"],  # sysfs: even root cannot
        ["train", "--resume", str(finished_run)],  # finished: nothing to resume
        ["train", "--resume", str(finished_run), "--steps", "9000"],
        ["train", "--resume", str(tmp_path / "missing")],
    ]
    for args in cases:
        capsys.readouterr()
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("npvdqn: error: ") and err.count("\n") == 1, (args, err)
    assert not (tmp_path / "x.png").exists()


def test_checkpoints_fall_every_checkpoint_every_steps_and_at_the_end():
    every_1000 = checkpoint.Checkpointer(make_runner(Config(steps=5000, eval_every=500,
                                                            checkpoint_every=1000)), "unused")
    assert [n for n in range(1, 11) if every_1000.due(n)] == [2, 4, 6, 8, 10]
    at_end = checkpoint.Checkpointer(make_runner(Config(steps=5000, eval_every=500)), "unused")
    assert [n for n in range(1, 11) if at_end.due(n)] == [10]


def test_write_run_keeps_only_the_checkpoint_it_is_told_to(finished_run, tmp_path):
    result = npvdqn.read_run(finished_run)
    kept, replaced = tmp_path / "kept", tmp_path / "replaced"
    for out in (kept, replaced):
        shutil.copytree(finished_run, out)
    npvdqn.write_run(result, kept, overwrite=True, keep=("checkpoint",))
    npvdqn.write_run(result, replaced, overwrite=True)  # a run that saved no checkpoint
    assert checkpoint.load(kept, with_outputs=False).periods_done == 10
    assert not (replaced / "checkpoint").exists()
    assert (replaced / "episodes.csv").read_bytes() == (finished_run / "episodes.csv").read_bytes()


def test_a_crash_between_the_period_files_and_the_state_keeps_the_previous_checkpoint(
        finished_run, tmp_path, monkeypatch):
    trained = checkpoint.load(finished_run)
    folder = tmp_path / "checkpoint"
    checkpoint.save(folder, trained._replace(periods_done=5, outputs=trained.outputs[:5]))
    real_write = checkpoint.write_atomic

    def crash_at_the_state(path, data):
        if path.name == checkpoint.STATE_FILE:
            raise OSError("simulated crash before the state file")
        return real_write(path, data)

    monkeypatch.setattr(checkpoint, "write_atomic", crash_at_the_state)
    with pytest.raises(OSError, match="simulated crash"):
        checkpoint.save(folder, trained, periods_from=5)
    monkeypatch.undo()
    assert len(list((folder / checkpoint.PERIODS_DIR).iterdir())) == 10  # written, not used
    loaded = checkpoint.load(folder)
    assert loaded.periods_done == 5
    assert_identical(loaded.outputs, trained.outputs[:5])


def test_a_period_file_of_another_run_is_refused(finished_run, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(finished_run, copy)
    saved = checkpoint.load(copy, with_outputs=False)
    checkpoint.write_atomic(copy / "checkpoint" / checkpoint.STATE_FILE,
                            checkpoint.state_bytes(saved._replace(run_id="another run")))
    assert checkpoint.load(copy, with_outputs=False).periods_done == 10  # the agent still loads
    with pytest.raises(checkpoint.CheckpointError, match="belongs to another run"):
        checkpoint.load(copy)


# ---- Gymnasium (host) runs: the pickled environments make them resumable too ----

HOST = Config(env="gymnasium:CartPole-v1", seeds=2, envs_per_seed=2, steps=2000, eval_every=500,
              learning_starts=200, eval_episodes=2, checkpoint_every=500)


class Stop(Exception):
    pass


def test_a_host_run_stopped_and_resumed_equals_the_uninterrupted_one(tmp_path, monkeypatch,
                                                                     capsys):
    whole, stopped = tmp_path / "whole", tmp_path / "stopped"
    written = []
    real_write = checkpoint.write_atomic
    monkeypatch.setattr(checkpoint, "write_atomic",
                        lambda path, data: written.append(path.name) or real_write(path, data))
    npvdqn.train(HOST, out=whole, checkpoints=True)
    # A save writes only the new period's file, then the state: each file is written once.
    assert written == ["00000.msgpack", checkpoint.STATE_FILE, "00001.msgpack",
                       checkpoint.STATE_FILE, "00002.msgpack", checkpoint.STATE_FILE,
                       "00003.msgpack", checkpoint.STATE_FILE]
    monkeypatch.undo()

    def stop_after_two(periods_done, output, runners):
        if periods_done == 2:
            raise Stop
    with pytest.raises(Stop):
        npvdqn.train(HOST, out=stopped, checkpoints=True, observers=[stop_after_two])
    saved = checkpoint.load(stopped)
    assert saved.periods_done == 2 and saved.host_envs and not (stopped / "episodes.csv").exists()
    built = []  # host runners built (each makes a Gymnasium env to read its spaces)
    real_spaces = host.spaces
    monkeypatch.setattr(host, "spaces", lambda config: built.append(config) or real_spaces(config))
    npvdqn.resume(stopped)
    assert built == [HOST]  # one runner: the checkpoint is checked with it and trained on
    for name in COMPARED:
        assert (stopped / name).read_bytes() == (whole / name).read_bytes(), name
    policy = npvdqn.load_agent(stopped)
    assert built == [HOST, HOST] and policy.runner.config == HOST
    with pytest.raises(ConfigError, match="only JAX environments record their states"):
        npvdqn.greedy_rollout(policy)

    policy = npvdqn.load_agent(stopped, seed_index=1)
    assert policy(np.array([0.01, -0.02, 0.03, 0.0], np.float32)) in (0, 1)
    capsys.readouterr()
    assert main(["eval", str(stopped), "--episodes", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    returns = [float(line.split("return ")[1].split()[0]) for line in lines[1:3]]
    assert all(1 <= r <= 500 for r in returns)  # CartPole-v1: +1 per step, at most 500 steps


def test_a_killed_host_run_resumed_by_the_cli_equals_the_uninterrupted_one(tmp_path,
                                                                           cache_env):
    """The same as the compiled run's kill test, for a gymnasium: env (its envs pickled)."""
    config = dataclasses.replace(HOST, steps=4000)
    whole, out = tmp_path / "whole", tmp_path / "killed"
    npvdqn.train(config, out=whole)
    flags = ["--env", config.env, "--seeds", "2", "--envs-per-seed", "2", "--steps", "4000",
             "--eval-every", "500", "--learning-starts", "200", "--eval-episodes", "2",
             "--checkpoint-every", "500", "--quiet"]
    saved = train_and_kill_after_the_first_checkpoint(flags, out, cache_env)
    assert 0 < saved.periods_done < saved.config.num_evals and saved.config == config
    finish(npvdqn_cli(["train", "--resume", str(out)], cache_env))
    for name in COMPARED:
        assert (out / name).read_bytes() == (whole / name).read_bytes(), name


class Unpicklable(gymnasium.Env):
    """A one-observation env holding a lambda, which pickle refuses."""

    def __init__(self):
        self.action_space = gymnasium.spaces.Discrete(2)
        self.observation_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.reward_of = lambda action: float(action)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), self.reward_of(action), False, False, {}


def test_an_env_that_does_not_pickle_saves_the_agent_but_refuses_to_resume(tmp_path):
    if "npvdqn-test/Unpicklable-v0" not in gymnasium.registry:
        gymnasium.register(id="npvdqn-test/Unpicklable-v0", entry_point=Unpicklable,
                           max_episode_steps=5)
    config = Config(env="gymnasium:npvdqn-test/Unpicklable-v0", seeds=1, steps=40,
                    eval_every=20, eval_episodes=1, learning_starts=8, batch_size=8,
                    buffer_size=64, checkpoint_every=20)
    out = tmp_path / "run"

    def stop(periods_done, output, runners):
        raise Stop
    with pytest.warns(UserWarning, match="cannot be pickled"), pytest.raises(Stop):
        npvdqn.train(config, out=out, checkpoints=True, observers=[stop])
    assert npvdqn.load_agent(out)(np.zeros(1, np.float32)) in (0, 1)
    with pytest.raises(checkpoint.CheckpointError, match="could not be pickled"):
        checkpoint.load_for_resume(out)
