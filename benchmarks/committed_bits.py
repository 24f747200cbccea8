"""Train committed runs again with this checkout and compare their files byte for byte:

    python benchmarks/committed_bits.py [--runs RUN_FOLDER ...] [--processes 2]

A change that is meant to keep every committed run's episodes (a faster step, a refactor) is
checked with this before it lands. Each run folder's config.json is trained again in a
temporary folder (one process per run, `--processes` runs at a time), and its episodes.csv,
evals.csv and train_log.csv must equal the committed ones byte for byte. Without folders it
trains `RUNS`: one committed run of every kind of config in results/ (the compiled and the
Gymnasium runner; DQN and NPV-DQN, separate and shared; the paper, intent and gap selectors;
`largest`, `mix`, `perturb`, `hyperbolic`, three heads; an update every 1, 4 and 10 steps; time
limits as terminations): about 25 minutes on a 2-core machine, two at a time. Prints one line
per run and `identical=N differing=M`; exits with 1 where a run differs.

A run keeps its bits when its files are the committed bytes or, on a machine whose arithmetic
differs from the one that trained it, that machine's recorded hashes (`npvdqn.io.committed`):

    python benchmarks/committed_bits.py --record-as "AMD EPYC, AVX2, no AVX-512" --runs RUN ...

trains the runs with this checkout and records their hashes under that machine's name in
`results/bits_by_machine.json`, with the commit. Record only from a commit whose code is known
to keep the committed bits (one that passed this check where the committed runs reproduce).

A run whose bits a registered change moved (`results/moved_bits.json`, docs/bits.md) is not
compared with this checkout: it is listed as moved, with the change. It keeps its bits at the
commit it records, which

    python benchmarks/committed_bits.py --at-recorded-commit --runs RUN_FOLDER ...

checks: each run is trained with the package of the commit in its config.json, checked out in a
temporary git worktree (same Python and libraries), and compared in the same way.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import tyro

from npvdqn.io.committed import (
    MACHINES_FILE,
    keeps_its_bits,
    moved_by,
    run_key,
    sha256,
    train_again,
)
from npvdqn.io.provenance import git_commit
from npvdqn.io.tables import CSV_FILES

ROOT = Path(__file__).resolve().parents[1]
RUNS = (
    "results/study2/tuning/frozenlake/steps-10000",
    "results/study2/pilot/catch/npv",
    "results/study2/tuning/discountingchain/start",
    "results/study2/runs/discountingchain/perturb",
    "results/study2/runs/discountingchain/mix",
    "results/study2/runs/discountingchain/largest",
    "results/study2/pilot/frozenlake/npv",
    "results/study2/tuning/discountingchain/grid-6",
    "results/study/pilot/runs/deepsea/npv",
    "results/study/runs/deepsea/dqn",
    "results/study2/pilot/gridworld/npv",
    "results/study/runs/catch/hyperbolic",
    "results/study/runs/catch/heads3",
    "results/study2/pilot/cartpole/npv",
    "results/paper/cartpole/dqn",
    "results/paper/gridworld/dqn",
    "results/paper/cartpole/npv",
    "results/paper/selectors/cartpole-intent-gap",
    "results/paper/cartpole-literal/dqn",
    "results/study2/runs/cliffwalking/mix",
    "results/paper/gridworld/npv-0.7",
)


def recorded_commit(run: Path) -> str:
    """The commit a run's config.json records; ValueError if it was trained from a dirty
    checkout (no commit holds its code) or records none."""
    commit = json.loads((run / "config.json").read_text()).get("git_commit")
    if not commit or commit.endswith("+dirty"):
        raise ValueError(f"{run} records git_commit={commit!r}: no commit holds the code that "
                         "trained it")
    return commit


@contextlib.contextmanager
def checkout(commit: str):
    """The `src/` of `commit`, checked out in a temporary git worktree (removed afterwards)."""
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), commit], cwd=ROOT,
                       check=True, capture_output=True)
        try:
            yield tree / "src"
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                           capture_output=True)


def retrained(run: Path, at_recorded_commit: bool = False) -> tuple[list[str], dict[str, str]]:
    """Train `run`'s config again (with this checkout, or with the commit it records): the
    files that keep neither the committed bytes nor a recorded machine's hashes, and the new
    files' hashes."""
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        src = stack.enter_context(checkout(recorded_commit(run))) if at_recorded_commit else None
        out = Path(tmp) / "run"
        train_again(run, out, src=src)
        return keeps_its_bits(run, out, CSV_FILES), {n: sha256(out / n) for n in CSV_FILES}


def record(machine: str, hashes: dict[str, dict[str, str]]) -> None:
    """Add (or replace) this machine's hashes of the runs in `bits_by_machine.json`."""
    data = (json.loads(MACHINES_FILE.read_text()) if MACHINES_FILE.is_file() else
            {"about": "SHA-256 of committed runs' CSVs as other machines train them "
                      "(npvdqn.io.committed; benchmarks/committed_bits.py --record)",
             "machines": []})
    entry = next((m for m in data["machines"] if m["machine"] == machine), None)
    if entry is None:
        entry = {"machine": machine, "runs": {}}
        data["machines"].append(entry)
    entry["commit"] = git_commit()
    entry["runs"].update(hashes)
    MACHINES_FILE.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def main(runs: tuple[str, ...] = RUNS, processes: int = 2, record_as: str | None = None,
         at_recorded_commit: bool = False) -> None:
    """Train committed runs again and compare them byte for byte.

    Args:
        runs: Run folders (relative to the repository's root, or absolute).
        processes: Runs trained at the same time.
        record_as: Record the runs' hashes under this machine's name instead of comparing.
        at_recorded_commit: Train each run with the commit its config.json records.
    """
    folders = [ROOT / run for run in runs]  # an absolute `run` stays itself
    missing = [str(f) for f in folders if not (f / "config.json").is_file()]
    if missing:
        print(f"committed_bits: runs: {missing[0]} is not a run folder (it holds no "
              "config.json)", file=sys.stderr)
        sys.exit(2)
    if at_recorded_commit:
        try:
            for folder in folders:
                recorded_commit(folder)
        except ValueError as error:
            print(f"committed_bits: runs: {error}", file=sys.stderr)
            sys.exit(2)
    else:
        for folder in [f for f in folders if moved_by(f)]:
            change = moved_by(folder)
            print(f"moved by {change['commit'][:12]} ({change['what']}): checked at its own "
                  f"commit with --at-recorded-commit  {folder}", flush=True)
        folders = [f for f in folders if not moved_by(f)]
    differing, hashes = 0, {}
    with ThreadPoolExecutor(max(1, processes)) as pool:
        trained = pool.map(lambda f: retrained(f, at_recorded_commit), folders)
        for run, (bad, new) in zip(folders, trained, strict=True):
            hashes[run_key(run)] = new
            if record_as is not None:
                print(f"recorded  {run}", flush=True)
                continue
            differing += bool(bad)
            print(f"{'identical' if not bad else 'DIFFERS: ' + ', '.join(bad)}  {run}",
                  flush=True)
    if record_as is not None:
        record(record_as, hashes)
        return
    print(f"identical={len(folders) - differing} differing={differing}")
    sys.exit(1 if differing else 0)


if __name__ == "__main__":
    tyro.cli(main)
