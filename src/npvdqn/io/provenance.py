"""Where a run comes from: the package versions, the git commit, the processor, the command
(config.json and every job's record carry it)."""

from __future__ import annotations

import datetime
import importlib.metadata
import platform
import subprocess
import sys
from pathlib import Path

PACKAGES = ("npvdqn", "jax", "jaxlib", "flax", "optax", "numpy", "gymnasium", "gymnax", "pandas",
            "scipy")


OUTPUTS = "results"
"""The checkout's folder of committed outputs: a change there is not a change of the code."""


def git_commit() -> str | None:
    """The commit of the checkout this package runs from, if it is one, with '+dirty' where a
    tracked file outside `OUTPUTS` differs from it. A study rewrites its own committed record
    (study.json) while its cells train; that must not mark the cells' code as changed."""
    root = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ":/", f":(top,exclude){OUTPUTS}"],
                               cwd=root, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty.strip() else "")


def cpu_model() -> str:
    """The processor's name (floating-point results are bit-identical on the same one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance() -> dict:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "versions": versions,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "git_commit": git_commit(),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": sys.argv,
    }
