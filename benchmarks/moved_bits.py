"""Did learning move with the bits? Train committed study cells again with this checkout and
test the seed-paired difference against the committed cells (docs/bits.md, step 4):

    python benchmarks/moved_bits.py --study results/study2 \\
        --cells catch/dqn gridworld/dqn frozenlake/dqn cartpole/dqn \\
        --out results/moved_bits/one-head/study2.json

Each cell `ENV/AGENT` of the study folder (its `runs/ENV/AGENT`, every seed) is trained again
from its config.json (`npvdqn.io.committed.train_again`: a fresh process of one XLA thread,
`--processes` at a time) into `--work` (a temporary folder unless given), and both runs are
scored as the study scores them (its suite's environments, its normalisation.json): per seed
the normalised final and auc. Per metric, d(e, s) = retrained − committed, seed by seed;
D = the mean over the cells of their mean d (each cell weighing the same), with its 95%
stratified bootstrap interval, the two-sided sign-flip p of D = 0, and the TOST p against
±`--margin` (0.05, the powered study's margin): learning did not move where p_TOST < 0.05 on
both metrics. Also per cell: whether its CSVs kept their bytes.

Writes `--out` (JSON, with the commit and the command) and prints a table; exits with 1 where
a metric is not shown equivalent, 2 on bad input (one line).
"""

from __future__ import annotations

import json
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import tyro

from npvdqn.analysis import stats
from npvdqn.analysis.scores import METRICS, seed_scores
from npvdqn.experiments.presets import SUITES
from npvdqn.io.committed import keeps_its_bits, train_again
from npvdqn.io.folders import read_run, write_json
from npvdqn.io.provenance import git_commit
from npvdqn.io.tables import CSV_FILES

ROOT = Path(__file__).resolve().parents[1]
MARGIN = 0.05
"""The powered study's equivalence margin, in normalised score."""


def fail(option: str, value, allowed: str) -> None:
    print(f"moved_bits: {option}: {value!r}: {allowed}", file=sys.stderr)
    sys.exit(2)


def metric_test(differences: list[np.ndarray], margin: float) -> dict:
    """D of the per-cell paired differences, its interval and both tests' p-values."""
    interval = stats.task_means_ci(differences)
    p_tost = stats.tost_p(differences, margin)
    return {"D": interval.estimate, "ci95": [interval.low, interval.high],
            "p_difference": stats.sign_flip_p(differences), "p_tost": p_tost,
            "equivalent": bool(p_tost < stats.ALPHA)}


def main(study: Path, cells: tuple[str, ...], out: Path, work: Path | None = None,
         processes: int = 2, margin: float = MARGIN) -> None:
    """Retrain committed study cells and test retrained − committed for equivalence.

    Args:
        study: A committed study folder (its study.json names the suite).
        cells: ENV/AGENT of each cell to train again (at least 3).
        out: The JSON record to write.
        work: Where the retrained runs go (default: a temporary folder, removed).
        processes: Cells trained at the same time.
        margin: The equivalence margin δ (normalised score).
    """
    study = study if study.is_absolute() else ROOT / study
    if not (study / "study.json").is_file():
        fail("--study", str(study), "a study folder holding study.json")
    suite = json.loads((study / "study.json").read_text())["suite"]
    envs = {e.name: e for e in SUITES.get(suite, ())}
    if len(cells) < 3:
        fail("--cells", list(cells), "at least 3 cells (ENV/AGENT), the rule's minimum")
    for cell in cells:
        if cell.count("/") != 1 or not (study / "runs" / cell / "config.json").is_file():
            fail("--cells", cell, f"ENV/AGENT of a run under {study / 'runs'}")
        if cell.split("/")[0] not in envs:
            fail("--cells", cell, f"an environment of the {suite} suite: {', '.join(envs)}")
    if margin <= 0:
        fail("--margin", margin, "a number > 0")
    normalisation = json.loads((study / "normalisation.json").read_text())
    with tempfile.TemporaryDirectory() as tmp:
        base = work if work is not None else Path(tmp)

        def retrain(cell: str) -> Path:
            folder = base / cell
            if not (folder / "summary.json").is_file():
                train_again(study / "runs" / cell, folder)
            return folder

        with ThreadPoolExecutor(max(1, processes)) as pool:
            folders = list(pool.map(retrain, cells))
        rows, differences = [], {m: [] for m in METRICS}
        for cell, folder in zip(cells, folders, strict=True):
            env = envs[cell.split("/")[0]]
            old = seed_scores(read_run(study / "runs" / cell), env, normalisation)
            new = seed_scores(read_run(folder), env, normalisation)
            row = {"cell": cell, "seeds": int(old["final"].size),
                   "same_bytes": not keeps_its_bits(study / "runs" / cell, folder, CSV_FILES)}
            for metric in METRICS:
                d = stats.paired_differences([new[metric]], [old[metric]])[0]
                differences[metric].append(d)
                row[f"d_{metric}"] = float(d.mean())
            rows.append(row)
    tests = {m: metric_test(differences[m], margin) for m in METRICS}
    record = {"study": study.relative_to(ROOT).as_posix() if study.is_relative_to(ROOT)
              else str(study), "suite": suite, "commit": git_commit(), "margin": margin,
              "command": ["python", "benchmarks/moved_bits.py", *sys.argv[1:]],
              "cells": rows, "tests": tests,
              "learning_moved": not all(t["equivalent"] for t in tests.values())}
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, record)
    print("| cell | seeds | same bytes | mean d final | mean d auc |\n"
          "| --- | ---: | --- | ---: | ---: |")
    for row in rows:
        print(f"| {row['cell']} | {row['seeds']} | {'yes' if row['same_bytes'] else 'no'} | "
              f"{row['d_final']:+.4f} | {row['d_auc']:+.4f} |")
    for metric, t in tests.items():
        print(f"{metric}: D {t['D']:+.4f} [{t['ci95'][0]:+.4f}, {t['ci95'][1]:+.4f}], "
              f"p(D=0) {t['p_difference']:.4f}, p_TOST(±{margin}) {t['p_tost']:.4f}: "
              f"{'equivalent' if t['equivalent'] else 'NOT shown equivalent'}")
    sys.exit(1 if record["learning_moved"] else 0)


if __name__ == "__main__":
    tyro.cli(main)
