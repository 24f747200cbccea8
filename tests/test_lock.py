"""One process per results folder (npvdqn.util.lock): a second one stops in one line naming the
holder; a lock left by a killed process is taken over; the holder's run stays whole."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from npvdqn.io.checkpoint import load
from npvdqn.io.folders import read_run
from npvdqn.util import lock

NPVDQN = [sys.executable, "-m", "npvdqn.cli"]
HOLD = ("import sys, time; from npvdqn.util.lock import hold\n"
        "with hold(sys.argv[1]):\n"
        "    print('held', flush=True); time.sleep(600)\n")


def _holding_process(folder: Path) -> subprocess.Popen:
    """A process that holds `folder`'s lock until killed (it says so first)."""
    child = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE,
                             text=True)
    assert child.stdout.readline().strip() == "held"
    return child


def test_the_lock_names_its_holder_and_is_released(tmp_path):
    folder = tmp_path / "a" / "run"
    with lock.hold(folder) as path:
        assert path == tmp_path / "a" / ".run.lock"
        info = lock.holder(folder)
        assert info["pid"] == os.getpid() and info["started"] and info["host"]
        with lock.hold(folder):  # re-entrant within the process
            pass
        assert path.exists()
    assert not path.exists() and not (tmp_path / "a").exists()  # parents it made: removed
    assert not folder.exists()


def test_a_second_process_is_refused_while_the_first_holds(tmp_path):
    folder = tmp_path / "run"
    child = _holding_process(folder)
    try:
        with (pytest.raises(lock.FolderInUse, match=rf"in use by pid {child.pid} on "),
              lock.hold(folder)):
            pass
    finally:
        child.kill()
        child.wait()


def test_two_spellings_of_one_folder_share_its_lock(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    child = _holding_process(tmp_path / "real" / "run")
    try:
        with (pytest.raises(lock.FolderInUse, match=rf"in use by pid {child.pid} on "),
              lock.hold(tmp_path / "link" / "sub" / ".." / "run")):
            pass
    finally:
        child.kill()
        child.wait()


def test_a_lock_left_by_a_killed_process_is_taken_over(tmp_path):
    folder = tmp_path / "run"
    child = _holding_process(folder)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert lock.holder(folder)["pid"] == child.pid  # its file is still there, stale
    with lock.hold(folder):
        assert lock.holder(folder)["pid"] == os.getpid()
    assert not lock.lock_path(folder).exists()


def test_a_folder_inside_a_held_one_is_refused_unless_lent_by_its_holder(tmp_path,
                                                                         monkeypatch):
    """A study holds its folder for its cells too: another process may not hold a folder
    inside it, but the holder's own tasks, to which it lends the lock's token (lock.LENT), may;
    once the holder is gone (killed, its lock file left behind) the folder inside is free."""
    study = tmp_path / "study"
    cell = study / "runs" / "catch" / "npv"
    child = _holding_process(study)
    try:
        with (pytest.raises(lock.FolderInUse, match=rf"inside {study}, which is in use by pid "
                                                    rf"{child.pid} on "),
              lock.hold(cell)):
            pass
        assert not cell.exists() and not (study / "runs").exists()
        monkeypatch.setenv(lock.LENT, lock.holder(study)["token"])
        with lock.hold(cell):
            assert lock.holder(cell)["pid"] == os.getpid()
        monkeypatch.delenv(lock.LENT)
    finally:
        child.kill()
        child.wait()
    assert lock.lock_path(study).exists()  # stale: its holder was killed
    with lock.hold(cell):
        pass


def test_a_holder_lends_the_tokens_of_its_locks_and_holds_folders_inside_them(tmp_path):
    assert lock.lent_env() == {}
    with lock.hold(tmp_path / "a"):
        assert lock.lent_env() == {lock.LENT: lock.holder(tmp_path / "a")["token"]}
        with lock.hold(tmp_path / "a" / "b"):  # inside its own folder: this process's
            assert len(lock.lent_env()[lock.LENT].split(",")) == 2
    assert lock.lent_env() == {}


def test_train_into_a_cell_of_a_running_study_is_refused_naming_it(tmp_path):
    """`npvdqn train --overwrite` into a cell of a study that another process holds (a stand-in
    for a running `npvdqn study`, which holds its folder from its first step): one line naming
    the holder, exit 2, nothing written in the study's folder."""
    study = tmp_path / "q"
    child = _holding_process(study)
    try:
        cell = study / "runs" / "gridworld" / "npv"
        done = subprocess.run([*NPVDQN, "train", "--env", "gridworld", "--steps", "5000",
                               "--overwrite", "--quiet", "--out", str(cell)],
                              capture_output=True, text=True, timeout=120)
    finally:
        child.kill()
        child.wait()
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert lines[0] == (f"npvdqn: error: invalid out='{cell}': it is inside {study}, which is "
                        f"in use by pid {child.pid} on {lock.holder(study)['host']}, started "
                        f"{lock.holder(study)['started']}: -c {study}; wait for it to "
                        "end or give another folder")
    assert not study.exists()


@pytest.mark.parametrize("command", ["study", "sweep", "reproduce"])
def test_the_jobs_hold_their_folder_while_they_work(tmp_path, monkeypatch, command):
    """study, sweep and reproduce hold OUT's lock from their first step (checked where each
    starts its work; a stand-in stops the job there)."""
    import npvdqn.jobs.reproduce
    import npvdqn.jobs.study
    import npvdqn.jobs.sweep

    out = tmp_path / "job"
    seen = []

    def first_step(*args, **kwargs):
        seen.append(lock.holder(out))
        raise RuntimeError("stop here")

    module, name, call = {
        "study": (npvdqn.jobs.study, "plan", lambda: npvdqn.jobs.study.study(out=out, quick=True)),
        "sweep": (npvdqn.jobs.sweep, "read_sweep",
                  lambda: npvdqn.jobs.sweep.sweep(tmp_path / "s.toml", out=out)),
        "reproduce": (npvdqn.jobs.reproduce, "select",
                      lambda: npvdqn.jobs.reproduce.reproduce(out=out, quick=True)),
    }[command]
    monkeypatch.setattr(module, name, first_step)
    with pytest.raises(RuntimeError, match="stop here"):
        call()
    assert seen[0]["pid"] == os.getpid()
    assert not lock.lock_path(out).exists()


def test_two_processes_on_one_folder_one_refuses_every_command(tmp_path):
    """A real `npvdqn train` holds the folder; `train`, `train --overwrite`, `train --resume`,
    `study`, `sweep` and `reproduce` on it each stop in one line (exit 2) naming its pid,
    and its run is whole when it ends."""
    out = tmp_path / "run"
    sweep_file = tmp_path / "s.toml"
    sweep_file.write_text('[base]\nenv = "cartpole"\nseeds = 1\nsteps = 2000\n'
                          'eval_every = 1000\nlearning_starts = 500\n')
    first = subprocess.Popen([*NPVDQN, "train", "--env", "cartpole", "--seeds", "1",
                              "--steps", "60000", "--quiet", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while (lock.holder(out) or {}).get("pid") != first.pid:
        assert first.poll() is None, first.communicate()
        assert time.monotonic() < deadline, "the first run never took the lock"
        time.sleep(0.05)
    seconds = [*NPVDQN, "train", "--env", "cartpole", "--seeds", "1", "--seed", "7",
               "--steps", "2000", "--eval-every", "1000", "--learning-starts", "500",
               "--quiet", "--out", str(out)]
    others = {
        "train": seconds,
        "overwrite": [*seconds, "--overwrite"],
        "resume": [*NPVDQN, "train", "--resume", str(out)],
        "study": [*NPVDQN, "study", "--quick", "--out", str(out)],
        "sweep": [*NPVDQN, "sweep", str(sweep_file), "--out", str(out)],
        "reproduce": [*NPVDQN, "reproduce", "--quick", "--out", str(out)],
    }
    started = {name: subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True) for name, argv in others.items()}
    ended = {name: (p.wait(timeout=120), *p.communicate()) for name, p in started.items()}
    assert first.poll() is None, "the first run ended before the others tried: lengthen it"
    for name, (code, stdout, stderr) in ended.items():
        lines = stderr.strip().splitlines()
        assert code == 2 and len(lines) == 1, (name, code, stderr)
        assert f"in use by pid {first.pid} on " in lines[0], (name, lines)
        assert "Traceback" not in stderr and stdout == "", name
    assert first.wait(timeout=300) == 0, first.communicate()
    run = read_run(out)  # every file checked against summary.json
    assert run.config.seeds == 1 and run.config.steps == 60_000
    assert load(out).periods_done == run.config.num_evals  # its checkpoint whole too
    assert not lock.lock_path(out).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "s.toml"]
