"""The three-line Python API: `train(Config(...))` returns the run's tables.

    import npvdqn
    result = npvdqn.train(npvdqn.Config(env="gridworld", algo="npv", seeds=3, steps=20_000))
    result.episodes.groupby("seed")["return"].tail(5)
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.config import Config, ConfigError
from npvdqn.results import RunResult, check_output_dir, from_output, write_run
from npvdqn.trainer import (
    PeriodOutput,
    RunnerState,
    TrainOutput,
    env_for,
    join_periods,
    make_trainer,
    seed_keys,
)

if TYPE_CHECKING:
    from npvdqn.checkpoint import Checkpoint


class _ProgressBar:
    """A rich progress bar, updated between evaluation periods (never inside the program)."""

    def __init__(self, config: Config):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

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

    def update(self, periods_done: int, output: PeriodOutput, runners: RunnerState) -> None:
        steps = output.steps
        done = periods_done * self.config.eval_every
        finished = steps.done.sum()
        recent = (steps.episode_return * steps.done).sum() / max(finished, 1)
        elapsed = time.perf_counter() - self.start
        self.progress.update(self.task, completed=done, ret=float(recent),
                             rate=done * self.config.seeds / max(elapsed, 1e-9))


class PeriodObserver(Protocol):
    """Called on the host after each evaluation period (progress, logging, checkpoints).

    `periods_done` counts the finished periods (1-based); `output` is that period's numpy
    output; `runners` is the batched training state after it (do not modify it).
    """

    def __call__(self, periods_done: int, output: PeriodOutput, runners: RunnerState) -> None: ...


def run_periods(config: Config, *, observers: Sequence[PeriodObserver] = (), workers: int = 1,
                start_from: Checkpoint | None = None) -> tuple[TrainOutput, dict]:
    """Run the compiled period program once per evaluation period; return the joined run.

    Identical, bit for bit, to `jax.jit(make_train(config))(keys)`: the same program, cut at
    the evaluation boundaries so that the host can observe the run between the periods.
    `workers` > 1 splits the seeds over that many processes, one per CPU core (0: one per
    available core for runs of 100,000 steps or more in all), with the same result
    (npvdqn.parallel).
    `start_from` (a checkpoint.Checkpoint) continues a stopped run after its finished periods,
    with their outputs, so that the joined run is still the uninterrupted one (one process).
    """
    from npvdqn.parallel import resolve_workers, run_periods_parallel

    workers = resolve_workers(workers, config.seeds, config.seeds * config.steps)
    if workers > 1 and start_from is not None:
        raise ValueError("a run resumes in one process: give workers=1 with start_from")
    if workers > 1:
        return run_periods_parallel(config, workers=workers, observers=observers)
    keys = seed_keys(config)
    trainer = make_trainer(config)
    start = time.perf_counter()
    runners = jax.jit(trainer.init)(keys) if start_from is None else start_from.runners
    period = jax.jit(trainer.period, donate_argnums=0).lower(
        runners, keys, jnp.int32(0)).compile()
    compile_seconds = time.perf_counter() - start
    start = time.perf_counter()
    outputs = [] if start_from is None else list(start_from.outputs)
    for index in range(len(outputs), config.num_evals):
        runners, output = period(runners, keys, jnp.int32(index))
        outputs.append(jax.device_get(output))
        for observe in observers:
            observe(index + 1, outputs[-1], runners)
    runners = jax.block_until_ready(runners)
    run_seconds = time.perf_counter() - start
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *outputs)
    return join_periods(stacked, runners), {"compile_seconds": compile_seconds,
                                            "run_seconds": run_seconds}


def train(config: Config, *, out: str | Path | None = None, overwrite: bool = False,
          progress: bool = False, observers: Sequence[PeriodObserver] = (),
          workers: int = 1, start_from: Checkpoint | None = None) -> RunResult:
    """Train every seed of `config` in one compiled program; optionally write the run folder.

    The folder is checked before training starts (an existing non-empty one is refused
    unless `overwrite`), so a refused run costs nothing and writes nothing. `observers` are
    called after each evaluation period (see PeriodObserver); they never change a result.
    `workers`: processes to split the seeds over (0: one per CPU core); never changes a result.
    `start_from` continues a stopped run (see run_periods and checkpoint.resume).
    """
    if out is not None:
        check_output_dir(Path(out), overwrite=overwrite)
    from npvdqn import host

    if config.on_host:  # the env runs on the host (npvdqn.host), in this process
        host.inspect_env(config)
        if workers > 1:
            raise ConfigError("workers", workers, f"must be 0 or 1 for env={config.env!r}: "
                              "gymnasium: envs step in this one process")
    else:
        env_for(config)  # an unsupported env is a ConfigError before any training
    bar = _ProgressBar(config) if progress else None
    observers = [*observers, *([bar.update] if bar else [])]
    with bar or contextlib.nullcontext():
        if config.on_host:
            output, timings = host.run_host(config, observers=observers,
                                             start_from=start_from)
        else:
            output, timings = run_periods(config, observers=observers, workers=workers,
                                          start_from=start_from)
    result = from_output(config, output, timings)
    if out is not None:
        # Observers that write into `out` while training (checkpoints) name what they wrote.
        keep = tuple(entry for observe in observers for entry in getattr(observe, "writes", ()))
        write_run(result, Path(out), overwrite=overwrite, keep=keep)
    return result


def enable_compilation_cache(path: str | Path | None = None) -> Path | None:
    """Keep compiled programs on disk, so a run of an already-seen config skips compiling.

    The folder is `path`, else $NPVDQN_JAX_CACHE, else ~/.cache/npvdqn/jax; the value `off`
    turns the cache off. Cached programs are keyed by JAX on the program and its versions,
    so the cache never changes a result.
    """
    choice = str(path or os.environ.get("NPVDQN_JAX_CACHE", Path.home() / ".cache/npvdqn/jax"))
    if choice == "off":
        return None
    jax.config.update("jax_compilation_cache_dir", choice)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return Path(choice)
