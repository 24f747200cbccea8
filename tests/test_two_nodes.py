"""A real two-node Ray cluster on this one machine (issue 23): `npvdqn study --quick --address`
runs its cells on both nodes, writes CSVs byte-identical to a local study's, and completes when
the second node's raylet is killed mid-study (the cell it was training is retried on the head).

The nodes are two `ray start --block` processes, each the leader of its own session and with
its own `--temp-dir` and ports; teardown ends those two sessions' processes and nothing else
(never `ray stop`, which would stop every Ray on the machine). The commands are those of
docs/faults.md, "A two-node cluster on one machine".
"""

from __future__ import annotations

import contextlib
import os
import random
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from conftest import requires

AGENTS = ["dqn", "npv"]  # 2 environments x 2 agents: 4 cells, two rounds on two 1-CPU nodes
TASK = ":task_name:_train_cell"  # the line Ray writes in a worker's log when a cell starts
RAY = str(Path(sys.executable).with_name("ray"))


def _free_ports(count: int) -> list[int]:
    """Free ports between Ray's worker range (10002-19999, which `ray start` refuses) and the
    kernel's ephemeral range (32768 and up on Linux), drawn at random: no outgoing connection
    of another process (Ray's, in a test beside this one) can take one of them between this
    check and `ray start`, as one did with a port of the ephemeral range."""
    rng, ports = random.Random(secrets.randbits(64)), []
    while len(ports) < count:
        port = rng.randrange(20_000, 32_768)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        if port not in ports:
            ports.append(port)
    return ports


def _session_pids(sid: int) -> list[int]:
    """The processes of the session led by `sid` (a node's `ray start --block` and all it
    started: GCS, raylet, agents, workers)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid:  # stat: state ppid pgrp session ...
            pids.append(int(entry.name))
    return pids


def _end_session(sid: int) -> None:
    """SIGKILL to every process left in the session led by `sid` (ours alone)."""
    for pid in _session_pids(sid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _raylet_pid(sid: int) -> int:
    for pid in _session_pids(sid):
        try:
            exe = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            continue
        if exe.endswith(b"/raylet"):
            return pid
    raise AssertionError(f"no raylet in session {sid}")


def _cell_starts(temp_dir: Path) -> int:
    """How many cells (`_train_cell` tasks) the node of `temp_dir` has started."""
    return sum(path.read_text(errors="replace").count(TASK)
               for path in temp_dir.glob("session_latest/logs/worker-*.out"))


class TwoNodes:
    """A head and a second node of one CPU each, on loopback ports of their own."""

    def __init__(self, root: Path, env: dict[str, str]):
        self.root, self.env, self.nodes = root, env, {}
        gcs, client, dashboard, agent1, agent2 = _free_ports(5)
        self.address = f"127.0.0.1:{gcs}"
        common = ["--node-ip-address", "127.0.0.1", "--num-cpus", "1",
                  "--object-store-memory", str(100 * 1024**2), "--disable-usage-stats"]
        self.head_args = ["--head", "--port", str(gcs), "--ray-client-server-port", str(client),
                          "--include-dashboard", "false", "--dashboard-port", str(dashboard),
                          "--dashboard-agent-listen-port", str(agent1), *common]
        self.second_args = ["--address", self.address,
                            "--dashboard-agent-listen-port", str(agent2), *common]

    def start(self, name: str, args: list[str]) -> None:
        temp = self.root / name
        log = (self.root / f"{name}.log").open("w")
        self.nodes[name] = subprocess.Popen(
            [RAY, "start", *args, "--temp-dir", str(temp), "--block"], env=self.env,
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        log.close()

    def wait_for(self, nodes: int, deadline: float = 90) -> None:
        """Until `nodes` nodes are alive in the cluster (asked in a child process, as Ray's
        driver state must not stay in this one)."""
        probe = ("import ray, sys\nray.init(address=sys.argv[1], log_to_driver=False, "
                 "configure_logging=False)\nprint(sum(n['Alive'] for n in ray.nodes()))")
        end = time.monotonic() + deadline
        while time.monotonic() < end:
            for name, process in self.nodes.items():
                assert process.poll() is None, (self.root / f"{name}.log").read_text()
            try:
                done = subprocess.run([sys.executable, "-c", probe, self.address], env=self.env,
                                      capture_output=True, text=True, timeout=30)
                if done.returncode == 0 and int(done.stdout.split()[-1]) >= nodes:
                    return
            except (subprocess.TimeoutExpired, ValueError, IndexError):
                pass
            time.sleep(1)
        raise AssertionError(f"{nodes} nodes were not up within {deadline} s")

    def stop(self) -> None:
        """End the two nodes' sessions: SIGTERM to each `ray start --block` (it stops its
        processes), then SIGKILL to whatever of those sessions is left."""
        for process in reversed(self.nodes.values()):
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in self.nodes.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=20)
        for process in self.nodes.values():
            _end_session(process.pid)
            if process.poll() is None:
                process.wait(timeout=10)


def _cells(out: Path) -> dict[str, dict[str, bytes]]:
    cells = {}
    for folder in sorted((out / "runs").glob("*/*")):
        cells[f"{folder.parent.name}/{folder.name}"] = {
            name: (folder / name).read_bytes() for name in ("episodes.csv", "evals.csv")}
    return cells


STUDIES: list[subprocess.Popen] = []


def _start_study(out: Path, env: dict[str, str], *address: str) -> subprocess.Popen:
    """`npvdqn study --quick --agents dqn npv [--address A] --out OUT`, in a session of its
    own (a local study's Ray lives in it too), so that a failed test can end all of it."""
    study = subprocess.Popen(
        [sys.executable, "-m", "npvdqn.cli", "study", "--quick", "--agents", *AGENTS,
         *address, "--out", str(out)], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    STUDIES.append(study)
    return study


def _output(study: subprocess.Popen) -> str:
    """The study's output once it has ended, exit 0, every line its own (none of Ray's)."""
    output, _ = study.communicate(timeout=600)
    assert study.returncode == 0, output
    assert all(line.startswith("study: ") for line in output.splitlines()), output
    return output


@requires("ray", "sweep")
def test_a_quick_study_on_two_nodes_equals_the_local_one_and_survives_a_lost_node(tmp_path):
    # A token of this test's own: Ray 2.61 asks for one (token authentication is its default).
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": secrets.token_hex(16)}
    env.pop("RAY_ADDRESS", None)
    cells = 2 * len(AGENTS)

    # Short: a Unix socket's path (TEMP/session_*/sockets/...) must stay under 108 bytes,
    # which one under tmp_path is not.
    root = Path(tempfile.mkdtemp(prefix="npvray", dir="/tmp"))
    head, second = root / "head", root / "second"
    cluster = TwoNodes(root, env)
    try:
        # The local study the cluster's cells must equal, byte for byte.
        output = _output(_start_study(tmp_path / "local", env))
        expected = _cells(tmp_path / "local")
        assert len(expected) == cells, output

        cluster.start("head", cluster.head_args)
        cluster.wait_for(1)
        cluster.start("second", cluster.second_args)
        cluster.wait_for(2)

        # 1. The study on both nodes: cells on each, the same bytes as the local study's.
        output = _output(_start_study(tmp_path / "cluster", env, "--address", cluster.address))
        assert f"{cells}/{cells} cells in" in output, output
        on_head, on_second = _cell_starts(head), _cell_starts(second)
        assert on_head >= 1 and on_second >= 1 and on_head + on_second == cells
        assert _cells(tmp_path / "cluster") == expected

        # 2. Again into a new folder, the second node's raylet killed as its first cell
        # starts: that cell is trained again on the head, and the study completes.
        study = _start_study(tmp_path / "lost", env, "--address", cluster.address)
        end = time.monotonic() + 300
        while (_cell_starts(second) == on_second and study.poll() is None
               and time.monotonic() < end):
            time.sleep(0.05)
        assert _cell_starts(second) == on_second + 1, "the second node started no cell"
        os.kill(_raylet_pid(cluster.nodes["second"].pid), signal.SIGKILL)
        output = _output(study)
        assert f"{cells}/{cells} cells in" in output and "FAILED" not in output, output
        assert _cell_starts(head) == on_head + cells  # all of them, the lost one included
        assert _cells(tmp_path / "lost") == expected
    finally:
        for study in STUDIES:
            _end_session(study.pid)
        STUDIES.clear()
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)
    assert not any(_session_pids(p.pid) for p in cluster.nodes.values())
