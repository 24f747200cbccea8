"""Committed runs' bits on more than one machine: the bytes in `results/`, and the SHA-256 of
each CSV that the same config gave on a machine whose arithmetic differs.

XLA compiles for the CPU it runs on, so a machine with another instruction set (AVX-512 or
not) can give other last bits from the same program: the committed runs were trained on one
machine and do not come out byte for byte on another. `results/bits_by_machine.json` holds,
per machine, the hashes its training of each listed run gave, each recorded with a commit whose
code reproduced the committed bytes on the machine that made them (so the code, not the
machine, is what a later difference measures). A retrained run keeps its bits if its files
are the committed bytes or one recorded machine's hashes, file for file
(`benchmarks/committed_bits.py` and `tests/test_committed_runs.py` ask `keeps_its_bits`).

A machine entry may also say `"batch_dependent": true`: there a seed's training log depends in
its last bits on how many seeds train beside it (seen on this project's AVX2 machine: a 3-seed
run split 2 + 1 over two workers), so a worker split keeps episodes and evaluations exactly but
the training log only to rounding (`batch_dependent_here`, tests/test_parallel.py).

A change that alters a program's bits is registered in `results/moved_bits.json` (the rule is
docs/bits.md): the runs it moved keep their bits only at the commit each records, where
`train_again(run, out, src=...)` trains them with that commit's package (a git worktree), and
are no longer compared at a later commit (`moved_by`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

from npvdqn.io.provenance import cpu_model
from npvdqn.runners.threads import with_one_thread_flags

ROOT = Path(__file__).resolve().parents[3]
MACHINES_FILE = ROOT / "results" / "bits_by_machine.json"
MOVED_FILE = ROOT / "results" / "moved_bits.json"
"""The changes that moved committed runs' bits, each with its runs and its check (docs/bits.md)."""
TRAIN_AGAIN = ("import json, sys; from npvdqn.api import train; from npvdqn.config import Config; "
               "train(Config.from_dict(json.load(open(sys.argv[1]))['config']), out=sys.argv[2])")
"""The child that trains a stored config: only `npvdqn.api.train` and `Config.from_dict`, which
every commit since the run folders' config.json has, so that it runs another commit's package."""


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def recorded_machines() -> list[dict]:
    """Every machine of `bits_by_machine.json` (empty when there is none)."""
    if not MACHINES_FILE.is_file():
        return []
    return json.loads(MACHINES_FILE.read_text())["machines"]


def moved_changes() -> list[dict]:
    """Every registered change that moved committed runs' bits, oldest first (none: [])."""
    if not MOVED_FILE.is_file():
        return []
    return json.loads(MOVED_FILE.read_text())["changes"]


def moved_by(run: Path) -> dict | None:
    """The newest registered change that moved this committed run's bits, or None."""
    key = run_key(run)
    return next((c for c in reversed(moved_changes()) if key in c["runs"]), None)


def train_again(run: Path, out: Path, *, src: Path | None = None) -> None:
    """Train `run`'s config.json again into `out`, in a fresh process of one XLA thread; with
    `src`, with the package in that folder (another commit's `src/`) instead of this one.
    CalledProcessError, with the child's stderr, if it fails."""
    env = dict(os.environ, XLA_FLAGS=with_one_thread_flags(os.environ.get("XLA_FLAGS", "")))
    if src is not None:
        env["PYTHONPATH"] = str(src)
    subprocess.run([sys.executable, "-c", TRAIN_AGAIN, str(Path(run) / "config.json"), str(out)],
                   check=True, capture_output=True, text=True, env=env)


MIN_CHECK_CELLS = 3
"""The rule's smallest subset of study cells a change trains again (docs/bits.md, step 4)."""
EQUIVALENCE_MARGIN = 0.05
"""The rule's widest margin for "learning did not move": the powered study's δ."""


def _git(*args: str, root: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)


def in_history(commit: str, root: Path = ROOT) -> bool:
    """Whether the checkout's git history holds `commit` (a shallow clone may not)."""
    return _git("cat-file", "-e", f"{commit}^{{commit}}", root=root).returncode == 0


def change_problems(change: dict, root: Path = ROOT) -> list[str]:
    """What a registered change (an entry of moved_bits.json) lacks of the rule: its commit and
    the words of its message that say it moves bits (`says`, or else its subject; checked
    against git where the history holds the commit), committed runs that exist, checks made at
    its commit on at least MIN_CHECK_CELLS cells of every seed that found both metrics
    equivalent within EQUIVALENCE_MARGIN. Empty: it keeps the rule."""
    problems, commit = [], change.get("commit", "")
    says = change.get("says", change.get("subject", ""))
    if len(commit) != 40 or "moves the bits" not in says:
        problems.append(f"commit {commit!r} saying {says!r}: a commit whose message says it "
                        "moves the bits")
    elif in_history(commit, root):
        subject, _, body = _git("log", "-1", "--format=%s%n%b", commit,
                                root=root).stdout.partition("\n")
        message = " ".join(f"{subject} {body}".split())
        if subject != change.get("subject"):
            problems.append(f"{commit[:12]}'s subject is {subject!r}, not the recorded one")
        if " ".join(says.split()) not in message:
            problems.append(f"{commit[:12]}'s message does not say {says!r}")
    if not change.get("runs"):
        problems.append("no committed run: a change that moved none needs no entry")
    problems += [f"run {run}: no config.json" for run in change.get("runs", ())
                 if not (root / run / "config.json").is_file()]
    if not change.get("checks"):
        problems.append("no check that learning did not move")
    for name in change.get("checks", ()):
        check = json.loads((root / name).read_text())
        if check["commit"] != commit:
            problems.append(f"{name}: made at {check['commit']}, not at the change")
        if len(check["cells"]) < MIN_CHECK_CELLS or check["margin"] > EQUIVALENCE_MARGIN:
            problems.append(f"{name}: {len(check['cells'])} cells at margin {check['margin']}: "
                            f"at least {MIN_CHECK_CELLS}, at most {EQUIVALENCE_MARGIN}")
        for cell in check["cells"]:
            run = root / check["study"] / "runs" / cell["cell"] / "config.json"
            if cell["seeds"] != json.loads(run.read_text())["config"]["seeds"]:
                problems.append(f"{name}: {cell['cell']} with {cell['seeds']} seeds, not all")
        problems += [f"{name}: {metric} not shown equivalent (p_TOST {test['p_tost']})"
                     for metric, test in check["tests"].items() if not test["equivalent"]]
    return problems


def cpu_signature() -> str:
    """The processor's name and whether it has AVX-512, which XLA's CPU code depends on."""
    name, flags = cpu_model(), ""
    with contextlib.suppress(OSError):
        flags = next((line for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("flags")), "")
    return f"{name}; avx512f: {'yes' if ' avx512f' in flags else 'no'}"


def batch_dependent_here() -> bool:
    """Whether this machine is recorded as one where a seed's last bits depend on its batch."""
    here = cpu_signature()
    return any(m.get("batch_dependent") and m.get("cpu_signature") == here
               for m in recorded_machines())


def run_key(run: Path) -> str:
    """A committed run's name in `bits_by_machine.json`: its folder relative to the root."""
    return Path(run).resolve().relative_to(ROOT).as_posix()


def keeps_its_bits(run: Path, retrained: Path, names: tuple[str, ...]) -> list[str]:
    """The files of `names` in which `retrained` matches neither the committed run's bytes nor
    any recorded machine's hashes of them (empty: the run kept its bits). A machine matches
    only as a whole: every file is the committed one, or every file one machine's."""
    committed = [n for n in names if (retrained / n).read_bytes() != (run / n).read_bytes()]
    if not committed:
        return []
    hashes = {n: sha256(retrained / n) for n in names}
    for machine in recorded_machines():
        if machine["runs"].get(run_key(run)) == hashes:
            return []
    return committed
