"""The three-line Python API: `train(Config(...))` returns the run's tables.

    import npvdqn
    result = npvdqn.train(npvdqn.Config(env="gridworld", algo="npv", seeds=3, steps=20_000))
    result.episodes.groupby("seed")["return"].tail(5)
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from npvdqn.config import Config
from npvdqn.errors import (
    DivergenceError,
    DivergenceWarning,
    Interrupted,
    RunFolderError,
    WorkerLost,
)
from npvdqn.io.checkpoint import Checkpoint, Checkpointer, load_for_resume, place_for_resume
from npvdqn.io.divergence import describe_bad_value, first_bad_value
from npvdqn.io.folders import RunPlace, place_for
from npvdqn.io.provenance import provenance
from npvdqn.io.summary import from_output
from npvdqn.io.tables import RunResult
from npvdqn.runners import PeriodObserver, PeriodOutput, Runner, make_runner
from npvdqn.runners.sizes import check_fits

# Where the output is not a terminal (a pipe, a log file) rich draws the bar once, at the end,
# 80 columns wide, and cuts what does not fit with "…"; this width keeps the whole line.
LOG_WIDTH = 160


class _ProgressBar:
    """A rich progress bar, updated between evaluation periods (never inside the program)."""

    def __init__(self, config: Config):
        self.config = config
        console = Console()
        if not console.is_terminal:
            console = Console(width=LOG_WIDTH)
        self.progress = Progress(
            TextColumn(f"{config.algo} {config.env} x{config.seeds} seeds"), BarColumn(),
            TextColumn("{task.completed:,}/{task.total:,} steps"),
            TextColumn("{task.fields[rate]:,.0f} steps/s"),
            TextColumn("recent return {task.fields[ret]:.1f}"), TimeElapsedColumn(),
            console=console)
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


class _DivergenceWatch:
    """A PeriodObserver, run before the others: stops the run (on_divergence="stop") at the
    first non-finite loss, Q-mean or TD-target variance of a period, or warns once ("warn").

    It reads the numpy metrics of each period, outside the compiled program, so it works
    the same for every runner; `periods_done` counts the periods seen (for Ctrl-C's message).
    """

    def __init__(self, config: Config, periods_done: int = 0):
        self.config = config
        self.periods_done = periods_done
        self.warned = False

    def __call__(self, periods_done: int, output: PeriodOutput, runners: Any) -> None:
        self.periods_done = periods_done
        if self.warned:
            return
        first_step = (periods_done - 1) * self.config.eval_every
        bad = first_bad_value(self.config, output.metrics, first_step=first_step)
        if bad is None:
            return
        if self.config.on_divergence == "stop":
            raise DivergenceError(f"training diverged, {describe_bad_value(bad)}; stopped "
                                  "(nothing more written; pass --on-divergence warn to finish "
                                  "the run and record it in summary.json)")
        self.warned = True
        warnings.warn(f"training diverged, {describe_bad_value(bad)}; going on "
                      "(on_divergence='warn'), recorded in summary.json", DivergenceWarning,
                      stacklevel=2)


def train(config: Config, *, out: str | Path | None = None, overwrite: bool = False,
          progress: bool = False, observers: Sequence[PeriodObserver] = (),
          workers: int = 1, checkpoints: bool = False) -> RunResult:
    """Train every seed of `config` in one compiled program; optionally write the run folder.

    The folder is checked before training starts (an existing non-empty one is refused
    unless `overwrite`; so are the working folder, a folder above it and one this process
    cannot write), so a refused run costs nothing and writes nothing. A run that replaces
    another trains in a staging folder beside it (`folders.place_for`) and is swapped in
    only when it has finished: a kill at any moment leaves the old run whole. `checkpoints`:
    save the training state (in OUT/checkpoint, or the staging folder) every
    `config.checkpoint_every` steps and at the end, so that `resume` can continue a killed
    run. `observers` are called after each evaluation period (see PeriodObserver); they never
    change a result. `workers`: processes to split the seeds over (0: one per CPU core);
    never changes a result. A non-finite metric stops the run with DivergenceError (see
    `config.on_divergence`); Ctrl-C raises Interrupted, which says what was saved.
    """
    if out is None:  # an unsupported env: ConfigError from make_runner, before anything
        return _train(make_runner(config, workers=workers), None, progress=progress,
                      observers=observers)
    with place_for(Path(out), overwrite=overwrite) as place:  # the folder held, checked
        return _train(make_runner(config, workers=workers), place, progress=progress,
                      observers=observers, checkpoints=checkpoints)


def resume(run: str | Path, *, progress: bool = False,
           observers: Sequence[PeriodObserver] | Callable[[Config], Sequence[PeriodObserver]]
           = ()) -> RunResult:
    """Continue the stopped run in folder `run` from its last checkpoint, with its stored config.

    `run` may also be its checkpoint folder; the results always go to the run folder. An
    `--overwrite` run of that folder that was stopped is the one continued (see
    `checkpoint.resume_folders`), and it replaces the old run when it finishes. The run folder
    is written as if the run had never stopped (the timings in summary.json are those of the
    resumed part), and checkpoints go on at the stored `checkpoint_every`. `observers` may be
    a function of the stored config that gives them (the command line's TensorBoard logger).
    """
    with place_for_resume(run) as place:
        checkpoint, runner = load_for_resume(place.work)  # the runner its state was checked with
        found = observers(checkpoint.config) if callable(observers) else observers
        return _train(runner, place, progress=progress, observers=found, checkpoints=True,
                      start_from=checkpoint)


def _train(runner: Runner, place: RunPlace | None, *, progress: bool,
           observers: Sequence[PeriodObserver], checkpoints: bool = False,
           start_from: Checkpoint | None = None) -> RunResult:
    """Train the run of `runner` (the one runner of the run, handed to its checkpointer too)
    into `place.work` (checkpoints), then write the run folder `place.out` from it; `place`
    owns what a run that stops or cannot write leaves behind.

    `start_from` (a checkpoint.Checkpoint) continues a stopped run after its finished periods,
    so that the joined run is still the uninterrupted one (one process).
    """
    config = runner.config
    out, work = (place.out, place.work) if place else (None, None)
    # A run that cannot fit in memory: ConfigError before compiling (the runner's own trainer:
    # every runner but the host one is a CompiledRunner, and a host run is not checked).
    check_fits(config, trainer=None if config.on_host else runner.trainer)
    watch = _DivergenceWatch(config, start_from.periods_done if start_from else 0)
    saver = Checkpointer(runner, work, resumed=start_from) if checkpoints else None
    bar = _ProgressBar(config) if progress else None
    observers = [watch, *([saver] if saver else []), *observers, *([bar.update] if bar else [])]
    made_by = provenance()  # the commit and versions that start the training
    try:
        with bar or contextlib.nullcontext():
            output, timings = runner.run(observers=observers, start_from=start_from)
    except KeyboardInterrupt:
        if place:
            place.stopped(saved=_saved(saver))
        raise Interrupted(_interrupted(config, out, watch.periods_done, saver)) from None
    except DivergenceError:
        if place:
            place.stopped(saved=False)  # a diverged run resumes nowhere: the old run stays
        raise
    except WorkerLost as error:
        if place:
            place.stopped(saved=_saved(saver))
        stopped = _interrupted(config, out, watch.periods_done, saver, "stopped")
        raise WorkerLost(f"{error}; {stopped}") from None
    except OSError as error:  # a checkpoint could not be written (disk full, ...)
        raise _cannot_write(config, place, error, saver) from None
    result = from_output(config, output, timings, made_by)
    if place:
        # Observers that write into `work` while training (checkpoints) name what they wrote.
        keep = tuple(entry for observe in observers for entry in getattr(observe, "writes", ()))
        try:
            place.write(result, keep)
        except OSError as error:  # disk full, ...: write_run removed its temporary folder
            raise _cannot_write(config, place, error, None) from None
    return result


def _saved(saver: Checkpointer | None) -> bool:
    return saver is not None and saver.saved > 0


def _cannot_write(config: Config, place: RunPlace | None, error: OSError,
                  saver: Checkpointer | None) -> RunFolderError:
    """One line for a run whose files could not be written (disk full, ...). A checkpoint
    saved before (`saver`) is kept, to resume from once there is room; otherwise what the run
    wrote goes (`RunPlace.lost`), so the folder is as it was before the run."""
    out = place.out if place else None
    where = f" {error.filename}" if error.filename else ""
    head = f"invalid out={str(out)!r}: cannot write{where} ({error.strerror or error})"
    if _saved(saver):
        return RunFolderError(f"{head}; checkpoint at step {saver.saved * config.eval_every:,}"
                              f": free space and resume with `npvdqn train --resume {out}`")
    kept = ""
    if place:
        place.lost()
        kept = ", the run it replaces is whole" if place.replacing else ""
    return RunFolderError(f"{head}: this run is lost{kept}; free space or give another folder, "
                          "and train again")


def _interrupted(config: Config, out: Path | None, periods_done: int,
                 saver: Checkpointer | None, what: str = "interrupted") -> str:
    reached = f"{what} at step {periods_done * config.eval_every:,} of {config.steps:,}"
    if out is None:
        return reached
    if saver is None or saver.saved == 0:
        return (f"{reached}, before the first checkpoint: nothing saved, {out} is as it was "
                "(--checkpoint-every saves more often)")
    return (f"{reached}; checkpoint at step {saver.saved * config.eval_every:,}: resume with "
            f"`npvdqn train --resume {out}`")
