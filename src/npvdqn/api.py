"""The three-line Python API: `train(Config(...))` returns the run's tables.

    import npvdqn
    result = npvdqn.train(npvdqn.Config(env="gridworld", algo="npv", seeds=3, steps=20_000))
    result.episodes.groupby("seed")["return"].tail(5)
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import jax

from npvdqn.config import Config
from npvdqn.results import RunResult, check_output_dir, from_output, write_run
from npvdqn.trainer import make_train, seed_keys


class _ProgressBar:
    """A rich progress bar fed once per evaluation period from inside the compiled program."""

    def __init__(self, config: Config):
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.config = config
        self.progress = Progress(
            TextColumn(f"{config.algo} {config.env} x{config.seeds} seeds"), BarColumn(),
            TextColumn("{task.completed:,}/{task.total:,} steps"),
            TextColumn("{task.fields[rate]:,.0f} steps/s"),
            TextColumn("recent return {task.fields[ret]:.1f}"), TimeElapsedColumn(),
            transient=False)
        self.task = self.progress.add_task("train", total=config.steps, rate=0.0, ret=float("nan"))
        self.start = None

    def __enter__(self):
        self.progress.start()
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.progress.stop()

    def update(self, period_index, mean_return) -> None:
        done = (int(period_index) + 1) * self.config.eval_every
        elapsed = time.perf_counter() - self.start
        self.progress.update(self.task, completed=done, ret=float(mean_return),
                             rate=done * self.config.seeds / max(elapsed, 1e-9))


def train(config: Config, *, out: str | Path | None = None, overwrite: bool = False,
          progress: bool = False) -> RunResult:
    """Train every seed of `config` in one compiled program; optionally write the run folder.

    The folder is checked before training starts (an existing non-empty one is refused
    unless `overwrite`), so a refused run costs nothing and writes nothing.
    """
    if out is not None:
        check_output_dir(Path(out), overwrite=overwrite)
    keys = seed_keys(config)
    bar = _ProgressBar(config) if progress else None
    program = jax.jit(make_train(config, on_period=bar.update if bar else None))
    start = time.perf_counter()
    compiled = program.lower(keys).compile()
    compile_seconds = time.perf_counter() - start
    with bar or contextlib.nullcontext():
        start = time.perf_counter()
        output = jax.block_until_ready(compiled(keys))
    run_seconds = time.perf_counter() - start
    result = from_output(config, output,
                         {"compile_seconds": compile_seconds, "run_seconds": run_seconds})
    if out is not None:
        write_run(result, Path(out), overwrite=overwrite)
    return result
