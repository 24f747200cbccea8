"""Runners: who steps the environment around the one training step (`step.py`).

`make_runner(config, workers=…)` chooses, once per run: `CompiledRunner` (a JAX environment:
the whole run compiled, one program per evaluation period), `ParallelRunner` (the same, with
the seeds split over one process per core) or `HostRunner` (a `gymnasium:` environment stepped
in Python around compiled acting and learning). A run that trains in this process starts
JAX's backend with one XLA thread if it has not started yet (`threads.py`). Everything
else — `npvdqn.train`, checkpoints, saved agents — talks to the `Runner` interface of
`base.py` and never asks which it has.

Also public here, for the jobs: `env_for(config)`, the config's JAX environment (render, the
study's random scores), and `ONE_THREAD_XLA_FLAGS` / `one_thread_environment()`, what a process
that owns one core runs with (a study's Ray workers, `npvdqn bench`'s processes).
"""

from __future__ import annotations

from npvdqn.config import Config
from npvdqn.errors import ConfigError
from npvdqn.runners.base import PeriodObserver, PeriodOutput, Runner, TrainOutput
from npvdqn.runners.compiled import CompiledRunner, make_train
from npvdqn.runners.environment import env_for
from npvdqn.runners.host import HostRunner
from npvdqn.runners.parallel import ParallelRunner, resolve_workers
from npvdqn.runners.threads import ONE_THREAD_XLA_FLAGS, one_thread_environment, one_xla_thread

__all__ = ["ONE_THREAD_XLA_FLAGS", "CompiledRunner", "HostRunner", "ParallelRunner",
           "PeriodObserver", "PeriodOutput", "Runner", "TrainOutput", "env_for", "make_runner",
           "make_train", "one_thread_environment"]


def make_runner(config: Config, *, workers: int = 1) -> Runner:
    """The runner of `config`; `workers` processes for a compiled run (0: one per available
    core for runs of 100,000 steps or more in all; see `parallel.resolve_workers`)."""
    if config.on_host:
        if workers > 1:
            raise ConfigError("workers", workers, f"must be 0 or 1 for env={config.env!r}: "
                              "gymnasium: envs step in this one process")
        one_xla_thread()
        return HostRunner(config)
    workers = resolve_workers(workers, config.seeds, config.seeds * config.steps)
    if workers > 1:
        return ParallelRunner(config, workers)
    one_xla_thread()
    return CompiledRunner(config)
