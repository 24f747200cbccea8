"""Reproduce the paper's experiments end to end: train every preset run, then plot and report.

    npvdqn reproduce --out results/paper            # 10 seeds × 100,000 steps per run
    npvdqn reproduce --out /tmp/smoke --quick       # 2 seeds, seconds per run
    npvdqn plot --out results/paper                 # figures again, from disk
    npvdqn report --out results/paper               # report.md again, from disk

Runs land in `OUT/<experiment>/<run>/`. A finished run folder is skipped, so an interrupted
reproduction picks up where it stopped; `OUT/reproduce.json` records whether the folder holds
a quick or a full reproduction (the two are never mixed), the provenance and the wall times.
This is the one module that both trains and plots; the analysis modules only read files.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Annotated

import tyro

from npvdqn.config import Config
from npvdqn.experiments.presets import (
    EXPERIMENTS,
    MANIFEST,
    STUDY_MANIFEST,
    experiment_runs,
    read_manifest,
    run_dir,
)
from npvdqn.io.folders import holds_this_run, write_json
from npvdqn.io.provenance import provenance
from npvdqn.util.lock import holds_folder


class ReproduceError(ValueError):
    """A reproduction cannot run as asked (unknown experiment, quick/full mismatch)."""


def select(only: tuple[str, ...]) -> list[str]:
    """The experiments to run, in presets' order; all of them when `only` is empty."""
    unknown = [name for name in only if name not in EXPERIMENTS]
    if unknown:
        raise ReproduceError(f"invalid only={unknown[0]!r}: allowed: {', '.join(EXPERIMENTS)}")
    return [name for name in EXPERIMENTS if not only or name in only]


def _write_manifest(out: Path, manifest: dict) -> None:
    write_json(Path(out) / MANIFEST, manifest)  # a crash mid-write keeps the previous one


def _kind(is_quick: bool) -> str:
    return "a quick" if is_quick else "a full"


def _check_mode(out: Path, manifest: dict | None, *, quick: bool, overwrite: bool) -> dict:
    """Refuse to mix quick and full runs in one folder; with overwrite, clear the other kind."""
    if manifest is None or manifest["quick"] == quick:
        return manifest or {"quick": quick, "experiments": {}}
    if not overwrite:
        raise ReproduceError(
            f"invalid out={str(out)!r}: it holds {_kind(manifest['quick'])} reproduction and this "
            f"is {_kind(quick)} one; give another folder or pass --overwrite to replace it")
    for name in EXPERIMENTS:
        shutil.rmtree(Path(out) / name, ignore_errors=True)
    return {"quick": quick, "experiments": {}}


def _train_run(path: Path, config: Config, workers: int = 0) -> float:
    from npvdqn.api import train

    start = time.perf_counter()
    # overwrite: a folder without summary.json is debris of an interrupted write, not a result.
    train(config, out=path, overwrite=True, progress=True, workers=workers)
    return time.perf_counter() - start


def _run_experiment(out: Path, name: str, quick: bool, overwrite: bool, record: dict,
                    workers: int = 0) -> None:
    runs = experiment_runs(EXPERIMENTS[name], is_quick=quick)
    for run, config in runs.items():
        path = run_dir(out, name, run)
        if holds_this_run(path, config, overwrite=overwrite, whose="the preset"):
            print(f"skipping {name}/{run}: already done ({path})")
            continue
        print(f"training {name}/{run}: {config.algo} on {config.env}, "
              f"{config.seeds} seeds x {config.steps:,} steps")
        record.setdefault(name, {})[run] = {"train_seconds": _train_run(path, config, workers)}


ALL = tyro.conf.arg(help_behavior_hint="(default: all)")  # not tyro's "(default: )"


@holds_folder("out")  # one process per folder (npvdqn.util.lock)
def reproduce(out: Path = Path("results/paper"), quick: bool = False,
              only: Annotated[tuple[str, ...], ALL] = (), overwrite: bool = False,
              workers: int = 0) -> Path:
    """Train every preset run (or those of `only`), then write the figures and the report.

    Args:
        out: Folder of the reproduction: OUT/<experiment>/<run>/, figures/, report.md.
        quick: 2 seeds and 4,000 steps per run: checks the pipeline, says nothing of the paper.
        only: Experiments to run: cartpole, gridworld, cartpole-literal, selectors.
        overwrite: Retrain finished runs, and replace a reproduction of the other kind.
        workers: Processes to split each run's seeds over (0: one per CPU core); results are
            the same for any number.
    """
    start = time.perf_counter()
    # Taken before this call writes anything: its own reproduce.json and report.md, written
    # into a checkout (results/paper), would otherwise mark the commit "+dirty".
    made_by = provenance()
    out = Path(out)
    names = select(only)
    if out.exists() and not out.is_dir():
        raise ReproduceError(f"invalid out={str(out)!r}: it is a file; give a folder path")
    manifest = _check_mode(out, read_manifest(out), quick=quick, overwrite=overwrite)
    out.mkdir(parents=True, exist_ok=True)
    record = manifest["experiments"]
    for name in names:
        _run_experiment(out, name, quick, overwrite, record, workers)
        manifest.update(made_by)
        _write_manifest(out, manifest)  # after each experiment, so a crash keeps the times
    manifest["last_call"] = {"experiments": names, "train_and_skip_seconds":
                             time.perf_counter() - start}
    _write_manifest(out, manifest)
    plot(out)
    manifest["last_call"]["wall_seconds"] = time.perf_counter() - start
    _write_manifest(out, manifest)
    report(out)
    print(f"reproduction in {out}: report {out / 'report.md'}, "
          f"{manifest['last_call']['wall_seconds']:.1f} s")
    return out


def _require_runs(out: Path) -> None:
    from npvdqn.experiments.presets import read_experiments

    if not read_experiments(out):
        raise ReproduceError(f"invalid out={str(out)!r}: no finished preset runs in it; "
                             "run `npvdqn reproduce` first")


def plot(out: Path = Path("results/paper")) -> list[Path]:
    """Draw the figures of a reproduction again from its files (no training).

    Args:
        out: Folder of the reproduction.
    """
    from npvdqn.analysis import plots  # matplotlib is loaded only when figures are drawn

    _require_runs(Path(out))
    paths = plots.plot(Path(out))
    print(f"{len(paths)} figures in {Path(out) / plots.FIGURES_DIR}")
    return paths


def report(out: Path = Path("results/paper")) -> Path:
    """Write report.md again from a reproduction's or a study's files (no training).

    Args:
        out: Folder of the reproduction (or of a study: `npvdqn study`, figures too).
    """
    from npvdqn.analysis import report as reporting

    if (Path(out) / STUDY_MANIFEST).is_file():
        from npvdqn.jobs import powered, study, study3

        # A damaged study.json or normalisation.json, a missing cell or one of other settings
        # than its spec's: one line, before anything is written.
        manifest = study.check_readable(Path(out))
        expected = {"powered": powered.expected_cells, "study3": study3.expected_cells}
        cells = expected.get(manifest["suite"], study.expected_cells)(Path(out), manifest)
        study.check_cells(Path(out), manifest, cells)
        if manifest["suite"] == "spec":  # a study from a spec (npvdqn study --spec)
            from npvdqn.analysis.spec_report import write_spec_report

            path = write_spec_report(Path(out))
        elif manifest["suite"] == "powered":  # the second, powered study
            from npvdqn.analysis.powered import write_powered_report

            path = write_powered_report(Path(out))
        elif manifest["suite"] == "study3":
            from npvdqn.analysis.study3 import write_study3_report

            path = write_study3_report(Path(out))
        else:
            from npvdqn.analysis.study import write_study_report

            path = write_study_report(Path(out))
        print(f"report: {path}")
        return path
    _require_runs(Path(out))
    path = reporting.write_paper_report(Path(out))
    print(f"report: {path}")
    return path
