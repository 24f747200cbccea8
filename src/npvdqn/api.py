"""The three-line Python API: `train(Config(...))` returns the run's tables.

    import npvdqn
    result = npvdqn.train(npvdqn.Config(env="gridworld", algo="npv", seeds=3, steps=20_000))
    result.episodes.groupby("seed")["return"].tail(5)
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from npvdqn.checkpoint import Checkpoint, Checkpointer, load_for_resume
from npvdqn.config import Config
from npvdqn.results import RunResult, check_output_dir, from_output, write_run
from npvdqn.runners import PeriodObserver, PeriodOutput, make_runner


class _ProgressBar:
    """A rich progress bar, updated between evaluation periods (never inside the program)."""

    def __init__(self, config: Config):
        self.config = config
        self.progress = Progress(
            TextColumn(f"{config.algo} {config.env} x{config.seeds} seeds"), BarColumn(),
            TextColumn("{task.completed:,}/{task.total:,} steps"),
            TextColumn("{task.fields[rate]:,.0f} steps/s"),
            TextColumn("recent return {task.fields[ret]:.1f}"), TimeElapsedColumn())
        self.task = self.progress.add_task("train", total=config.steps, rate=0.0,
                                           ret=float("nan"))
        self.start = time.perf_counter()

    def __enter__(self):
        self.progress.start()
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.progress.stop()

    def update(self, periods_done: int, output: PeriodOutput, runners: Any) -> None:
        steps = output.steps
        done = periods_done * self.config.eval_every
        finished = steps.done.sum()
        recent = (steps.episode_return * steps.done).sum() / max(finished, 1)
        elapsed = time.perf_counter() - self.start
        self.progress.update(self.task, completed=done, ret=float(recent),
                             rate=done * self.config.seeds / max(elapsed, 1e-9))


def train(config: Config, *, out: str | Path | None = None, overwrite: bool = False,
          progress: bool = False, observers: Sequence[PeriodObserver] = (),
          workers: int = 1, start_from: Checkpoint | None = None) -> RunResult:
    """Train every seed of `config` in one compiled program; optionally write the run folder.

    The folder is checked before training starts (an existing non-empty one is refused
    unless `overwrite`), so a refused run costs nothing and writes nothing. `observers` are
    called after each evaluation period (see PeriodObserver); they never change a result.
    `workers`: processes to split the seeds over (0: one per CPU core); never changes a result.
    `start_from` (a checkpoint.Checkpoint) continues a stopped run after its finished periods,
    so that the joined run is still the uninterrupted one (one process; see `resume`).
    """
    if out is not None:
        check_output_dir(Path(out), overwrite=overwrite)
    runner = make_runner(config, workers=workers)  # an unsupported env: ConfigError here
    bar = _ProgressBar(config) if progress else None
    observers = [*observers, *([bar.update] if bar else [])]
    with bar or contextlib.nullcontext():
        output, timings = runner.run(observers=observers, start_from=start_from)
    result = from_output(config, output, timings)
    if out is not None:
        # Observers that write into `out` while training (checkpoints) name what they wrote.
        keep = tuple(entry for observe in observers for entry in getattr(observe, "writes", ()))
        write_run(result, Path(out), overwrite=overwrite, keep=keep)
    return result


def resume(run: str | Path, *, progress: bool = False,
           observers: Sequence[PeriodObserver] = ()) -> RunResult:
    """Continue the stopped run in folder `run` from its last checkpoint, with its stored config.

    The run folder is written as if the run had never stopped (the timings in summary.json are
    those of the resumed part), and checkpoints go on at the stored `checkpoint_every`.
    """
    checkpoint = load_for_resume(run)
    saver = Checkpointer(checkpoint.config, run, resumed=checkpoint)
    return train(checkpoint.config, out=run, overwrite=True, progress=progress,
                 observers=[saver, *observers], start_from=checkpoint)
