"""Ray with a deadline (npvdqn.util.cluster): an address where no cluster answers is one line within
a minute and creates nothing; a cell whose worker dies is trained again."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import requires

from npvdqn.errors import ConfigError
from npvdqn.util.cluster import host_port, reach

needs_ray = requires("ray", "sweep")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_host_port():
    assert host_port("127.0.0.1:6379") == ("127.0.0.1", 6379)
    assert host_port("ray://head.example:10001") == ("head.example", 10001)
    assert host_port("auto") is None


@needs_ray
@pytest.mark.parametrize("command", ["study", "sweep"])
def test_an_address_where_nothing_listens_is_one_line_and_creates_nothing(tmp_path, command):
    address = f"127.0.0.1:{_free_port()}"
    out = tmp_path / "deep" / "out"
    sweep_file = tmp_path / "s.toml"
    sweep_file.write_text('[base]\nenv = "gridworld"\nseeds = 1\nsteps = 1500\n'
                          'learning_starts = 500\neval_every = 500\n')
    argv = {"study": ["study", "--quick"], "sweep": ["sweep", str(sweep_file)]}[command]
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "npvdqn.cli", *argv, "--address", address,
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert time.monotonic() - start < 60
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert f"invalid address='{address}'" in lines[0] and "ray start --head" in lines[0]
    assert "Connection refused" in lines[0]
    assert not (tmp_path / "deep").exists()


@needs_ray
def test_a_silent_listener_is_given_up_at_the_deadline(monkeypatch):
    """Something listens but no Ray answers: ray.init would wait for minutes; reach stops it
    at the deadline (a token set, so that this Ray version tries to connect at all)."""
    monkeypatch.setenv("RAY_AUTH_TOKEN", "0" * 32)
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        address = f"127.0.0.1:{server.getsockname()[1]}"
        start = time.monotonic()
        with pytest.raises(ConfigError, match=r"no Ray cluster answered there within 4 s"):
            reach(address, deadline=4)
    assert time.monotonic() - start < 20


DYING_CELL = """
import os, pathlib

def train_cell(config, path):
    marker = pathlib.Path(path + ".tried")
    if not marker.exists():
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text("once")
        os._exit(1)  # the worker process dies mid-cell, as on a lost node
    return 1.5
"""


@needs_ray
def test_a_cell_whose_worker_dies_is_trained_again(tmp_path, monkeypatch, capfd):
    import npvdqn.jobs.study as study

    namespace = {"__name__": "npvdqn_dying_cell"}  # not importable: Ray ships it by value
    exec(DYING_CELL, namespace)
    monkeypatch.setattr(study, "_train_cell", namespace["train_cell"])
    cells = study.plan("core", ("dqn",), quick=True)[:1]
    record: dict = {}
    study.start_ray(None, tmp_path)
    try:
        failed = study.run_cells(cells, tmp_path, record=record)
    finally:
        study.stop_ray()
    assert failed == [] and record == {cells[0].label: {"train_seconds": 1.5}}
    assert Path(f"{cells[0].path(tmp_path).resolve()}.tried").exists()  # it died once
    # Ray's lines on the dead worker and the retry are in OUT/ray.log, not the output.
    lines = capfd.readouterr().out.splitlines()
    assert lines == ["study: 1/1 cells, 0 left, done (gridworld/dqn done in 2 s)"], lines
    assert "retried" in (tmp_path / "ray.log").read_text()
