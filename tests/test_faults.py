"""Faults that were tracebacks are one line with exit code 2 (issue 23): a full disk, a
read-only folder, a damaged study.json, a killed worker, bad gymnax arguments; config.json's
checksum; a study report that names its missing cells."""

from __future__ import annotations

import errno
import json
import pathlib
import signal
import subprocess
import sys
import time

import pytest
from conftest import requires

from npvdqn.cli import main
from npvdqn.config import Config, ConfigError
from npvdqn.io.folders import read_run

TINY = ["--env", "cartpole", "--seeds", "1", "--steps", "2000", "--eval-every", "1000",
        "--learning-starts", "500", "--quiet"]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    return err


def _full_disk(monkeypatch, name: str) -> None:
    """Writing the file `name` fails as on a full disk."""
    write_bytes = pathlib.Path.write_bytes

    def full(self, data):
        if self.name == name:
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return write_bytes(self, data)

    monkeypatch.setattr(pathlib.Path, "write_bytes", full)


def test_a_full_disk_keeps_the_old_run_and_removes_the_staging_folder(tmp_path, monkeypatch,
                                                                      capsys):
    out = tmp_path / "run"
    assert main(["train", *TINY, "--out", str(out)]) == 0
    before = read_run(out)
    capsys.readouterr()
    _full_disk(monkeypatch, "evals.csv")
    assert main(["train", *TINY, "--seed", "5", "--overwrite", "--out", str(out)]) == 2
    err = _one_line(capsys)
    assert "No space left on device" in err and "the run it replaces is whole" in err
    after = read_run(out)
    assert after.config == before.config and after.episodes.equals(before.episodes)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no .run.incoming, no temp


def test_a_full_disk_in_a_new_folder_leaves_it_empty(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    _full_disk(monkeypatch, "episodes.csv")
    assert main(["train", *TINY, "--out", str(out)]) == 2
    assert "this run is lost; free space" in _one_line(capsys)
    assert list(out.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    monkeypatch.undo()  # room again: the folder takes the run
    assert main(["train", *TINY, "--out", str(out)]) == 0


def test_a_study_out_that_cannot_be_written_is_one_line_before_ray(tmp_path, monkeypatch,
                                                                   capsys):
    """A read-only file system (as root, chmod does not stop writes: the failure is made)."""
    import os

    import npvdqn.util.lock

    def read_only(path, *args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(npvdqn.util.lock.os, "open", read_only)
    try:
        assert main(["study", "--quick", "--out", str(tmp_path / "s")]) == 2
    finally:
        monkeypatch.setattr(npvdqn.util.lock.os, "open", os.open)
    err = _one_line(capsys)
    assert f"cannot write in {tmp_path} (Read-only file system: its lock file" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("text, why", [("", "empty"), ("{not json", "not JSON"),
                                       ("[1, 2]", "a JSON list"),
                                       ('{"suite": "core", "cells": [1]}', "not a map")])
@pytest.mark.parametrize("command", ["study", "report"])
def test_a_damaged_study_json_is_one_line(tmp_path, capsys, command, text, why):
    out = tmp_path / "s"
    out.mkdir()
    (out / "study.json").write_text(text)
    argv = ["study", "--quick"] if command == "study" else ["report"]
    assert main([*argv, "--out", str(out)]) == 2
    err = _one_line(capsys)
    assert "study.json is damaged" in err and why in err, err


def test_a_killed_worker_is_one_line_and_the_run_resumes(tmp_path):
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "npvdqn.cli", "train", "--env", "cartpole", "--seeds", "2",
            "--steps", "12000", "--eval-every", "1000", "--checkpoint-every", "1000",
            "--learning-starts", "500", "--workers", "2", "--quiet", "--out", str(out)]
    first = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    state = out / "checkpoint" / "state.msgpack"
    deadline = time.monotonic() + 120
    while not state.exists():
        assert first.poll() is None, first.communicate()
        assert time.monotonic() < deadline, "no checkpoint in 2 minutes"
        time.sleep(0.1)
    children = pathlib.Path(f"/proc/{first.pid}/task/{first.pid}/children").read_text().split()
    assert len(children) == 2, children
    import os

    os.kill(int(children[0]), signal.SIGKILL)
    _, stderr = first.communicate(timeout=120)
    lines = stderr.strip().splitlines()
    assert first.returncode == 2 and len(lines) == 1, stderr
    assert "a training worker ended without a word" in lines[0]
    assert f"resume with `npvdqn train --resume {out}`" in lines[0]
    resumed = subprocess.run([sys.executable, "-m", "npvdqn.cli", "train", "--resume", str(out),
                              "--quiet"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert read_run(out).config.steps == 12_000


needs_gymnax = requires("gymnax", "gymnax")


@needs_gymnax
@pytest.mark.parametrize("argument, words", [
    ("mapping_seed=12345678901234567890", "must be within int32"),
    ("mapping_seed=true", "give a number like its default 0, not true/false"),
    ("mapping_seed=1.5", "give an integer like its default 0"),
])
def test_bad_gymnax_arguments_are_refused(argument, words):
    from npvdqn.runners import env_for

    with pytest.raises(ConfigError, match=words):
        env_for(Config(env=f"gymnax:DiscountingChain-bsuite({argument})"))


def test_an_edited_config_json_is_detected(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", *TINY, "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["files"]["config.json"]["sha256"]) == 64
    path = out / "config.json"
    path.write_text(path.read_text().replace("\"lr\": 0.0001", "\"lr\": 0.0002", 1))
    with pytest.raises(Exception, match=r"config.json is damaged .*SHA-256 differs"):
        read_run(out)


def test_the_study_report_names_a_missing_cell(tmp_path, capsys):
    """The committed study with one cell's summary.json gone: the report says which cell
    (before, the cell and its agent's aggregate row vanished without a word)."""
    import shutil

    from npvdqn.analysis.spec_report import load
    from npvdqn.analysis.study import build_study_report, with_missing_cells

    out = tmp_path / "study"
    source = pathlib.Path(__file__).resolve().parents[1] / "results" / "study"
    shutil.copytree(source, out, ignore=shutil.ignore_patterns("figures", "pilot"))
    (out / "runs" / "catch" / "mix" / "summary.json").unlink()
    data = load(out)
    report = with_missing_cells(data, build_study_report(data))
    first, second = report.split("\n\n")[:2]
    assert "catch/mix" in second and "1 of 63 cells have no finished run" in second
    assert "catch/mix" not in first
    assert "report: 1 of 63 cells have no finished run" in capsys.readouterr().out


RESULTS = pathlib.Path(__file__).resolve().parents[1] / "results"


def _linked_study(source: pathlib.Path, out: pathlib.Path) -> pathlib.Path:
    """A committed study's folder at `out`, every file a link to the committed one and no
    figures (a case rewrites what it changes; the checks refuse before reading the tables)."""
    import os
    import shutil

    shutil.copytree(source, out, copy_function=os.symlink,
                    ignore=shutil.ignore_patterns("figures", "pilot", "tuning"))
    (out / "report.md").unlink()
    (out / "report.md").write_bytes((source / "report.md").read_bytes())
    return out


def _rewritten(cell: pathlib.Path, **fields) -> None:
    """The cell's run written anew with `fields` changed in its config (seeds: its first ones
    kept), as a `npvdqn train --overwrite` of those settings would leave it."""
    import dataclasses

    from npvdqn.io.folders import write_run

    run = read_run(cell)
    config = dataclasses.replace(run.config, **fields)
    keep = {name: getattr(run, name)[lambda t: t["seed"].isin(config.seed_list)]
            for name in ("episodes", "evals", "train_log")}
    write_run(dataclasses.replace(run, config=config, **keep), cell, overwrite=True)


def _suite(out: pathlib.Path, suite: str) -> None:
    manifest = json.loads((out / "study.json").read_text())
    (out / "study.json").unlink()
    (out / "study.json").write_text(json.dumps({**manifest, "suite": suite}))


@pytest.mark.parametrize("study, change, words", [
    ("study", lambda out: __import__("shutil").rmtree(out / "runs/catch/mix"),
     "cell catch/mix is missing (no "),
    ("study", lambda out: (out / "runs/catch/mix/summary.json").unlink(),
     "cell catch/mix is incomplete (no "),
    ("study", lambda out: _rewritten(out / "runs/catch/npv", lr=0.001),
     "cell catch/npv is not the study's: its lr is 0.001, the study's spec asks 0.0001"),
    ("study", lambda out: _rewritten(out / "runs/catch/npv", seeds=1),
     "cell catch/npv is not the study's: it has 1 seeds, the study's spec asks 10"),
    ("study", lambda out: _suite(out, "minatar"),
     "names cell cartpole/heads3, which is no cell of the minatar suite"),
    ("study2", lambda out: __import__("shutil").rmtree(out / "runs/acrobot/mix"),
     "cell acrobot/mix is missing (no "),
])
def test_a_report_refuses_a_missing_or_changed_cell_and_keeps_the_old_one(
        tmp_path, capsys, study, change, words):
    """`npvdqn report` on a committed study with one thing changed: one line naming the cell
    and what differs from the spec, exit 2, report.md as it was and no figures drawn (before,
    the powered study's report dropped a missing cell without a word and every report took
    a cell of other settings; another suite over these cells, or one seed, was a traceback)."""
    out = _linked_study(RESULTS / study, tmp_path / study)
    change(out)
    assert main(["report", "--out", str(out)]) == 2
    err = _one_line(capsys)
    assert f"npvdqn: error: invalid out='{out}': " in err and words in err, err
    assert (out / "report.md").read_bytes() == (RESULTS / study / "report.md").read_bytes()
    assert not (out / "figures").exists()
