"""Reaching a Ray cluster with a deadline, before a study or sweep creates anything.

`ray.init(address=...)` retries for as long as nothing answers (more than ten minutes of
Ray's warnings for a port where nothing listens). `reach` asks first, within `DEADLINE`
seconds: a TCP connection to the address (refused or unreachable: said at once), then a
`ray.init` in a child process that is killed at the deadline, so this process never waits on
Ray. Any failure is a ConfigError on `address` (one line, exit code 2) that says what was
tried and how to start a cluster.
"""

from __future__ import annotations

import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from npvdqn.errors import ConfigError

DEADLINE = 30.0
"""Seconds `reach` waits for a cluster to answer, in all."""

START = ("start one with `ray start --head --port 6379` on the head node (`ray start "
         "--address HEAD:6379` on each other node; where this Ray version asks for an auth "
         "token, `ray get-auth-token` on the head prints it for ~/.ray/auth_token or "
         "RAY_AUTH_TOKEN on this machine), or leave --address out to use this machine's cores")

_PROBE = """
import sys
import ray
ray.init(address=sys.argv[1], include_dashboard=False, log_to_driver=False,
         configure_logging=False)
ray.shutdown()
"""


def host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of `host:port` or `ray://host:port`; None for `auto` and other forms."""
    match = re.fullmatch(r"(?:ray://)?\[?([^\]/]+?)\]?:(\d{1,5})/?", address.strip())
    return (match.group(1), int(match.group(2))) if match else None


def _refuse(address: str, what: str) -> ConfigError:
    return ConfigError("address", address, f"{what}; {START}")


def reach(address: str, *, deadline: float = DEADLINE) -> None:
    """Return if a Ray cluster answers at `address` within `deadline` seconds; ConfigError
    naming what was tried otherwise. Starts nothing that outlives the call."""
    start = time.monotonic()
    where = host_port(address)
    if where is not None:
        host, port = where
        try:
            socket.create_connection((host, port), timeout=min(5.0, deadline)).close()
        except OSError as error:
            why = error.strerror or type(error).__name__.replace("Error", " error").lower()
            raise _refuse(address, f"no Ray cluster there: a connection to {host}:{port} "
                                   f"failed ({why})") from None
    left = max(1.0, deadline - (time.monotonic() - start))
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    child = subprocess.Popen([sys.executable, "-c", _PROBE, address], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        _, stderr = child.communicate(timeout=left)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)
        child.communicate()
        raise _refuse(address, f"no Ray cluster answered there within {deadline:.0f} s "
                               "(ray.init waited for its GCS)") from None
    if child.returncode != 0:
        raise _refuse(address, f"Ray could not connect to it ({_last_error(stderr)})")


def _last_error(stderr: str) -> str:
    """The exception line of a child's traceback (or its last line), shortened."""
    lines = [line.strip() for line in stderr.strip().splitlines() if line.strip()]
    errors = [line for line in lines if re.match(r"[\w.]+(Error|Exception)\b", line)]
    line = (errors or lines or ["no message"])[-1]
    return line if len(line) <= 300 else line[:297] + "..."


def ray_messages_to(path: Path) -> None:
    """Send Ray's messages to this driver into the file `path`, not its output: the Python
    `ray` loggers, and the error lines Ray's listener thread prints (`(raylet) A worker
    died ...`, `Task ... will be retried`), which it writes with `print_to_stdstream`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    ray_logger = logging.getLogger("ray")
    for old in [h for h in ray_logger.handlers if getattr(h, "npvdqn", False)]:
        ray_logger.removeHandler(old)
        old.close()
    handler.npvdqn = True
    ray_logger.addHandler(handler)
    ray_logger.propagate = False
    try:
        import ray._private.worker as ray_worker
    except ImportError:  # another Ray layout: its lines stay in the output
        return

    def to_file(data, ignore_prefix: bool = False, **_):
        lines = data.get("lines", [])
        with path.open("a") as sink:
            for line in lines:
                sink.write(f"({data.get('pid', '')}) {line}\n")

    if hasattr(ray_worker, "print_to_stdstream"):
        ray_worker.print_to_stdstream = to_file
