"""What a study cell costs: environment steps per second of one process training a cell's seeds
of DQN, Rainbow and PPO in the powered study's settings, for a short run (timing only: no
study data is read or written beyond the powered study's frozen settings).

    XLA_FLAGS=--xla_cpu_multi_thread_eigen=false python benchmarks/cell_cost.py cartpole \\
        --steps 20000 --learners dqn rainbow ppo

`dqn` is the powered study's DQN cell (`presets.powered_config` with the environment's
settings in results/study2/tuning.json); `rainbow` the Rainbow preset with that cell's DQN
settings beside it (`presets.with_rainbow`, as study 3's plan sets it; the preset's C51
support, not study 3's per-environment one: the same cost); `ppo` PPO's defaults. Each learns
from step 128 and evaluates once, one episode a seed, at the end. Study 3's plan estimates its
compute from these numbers (results/study3/PLAN.md, "Compute").
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Literal

import tyro

import npvdqn
from npvdqn.experiments.presets import SUITES, powered_config, with_rainbow

ROOT = Path(__file__).resolve().parents[1]
ENVS = {e.name: e for e in SUITES["powered"]}


def cell_config(env: str, learner: str, *, steps: int, seeds: int) -> npvdqn.Config:
    suite_env = ENVS[env]
    settings = json.loads((ROOT / "results/study2/tuning.json").read_text())[env]["settings"]
    settings = {k: v for k, v in settings.items() if k != "steps"}
    base = powered_config(suite_env, "dqn", settings, seed=0, seeds=seeds)
    short = dict(steps=steps, eval_every=steps, eval_episodes=1, log_every=steps)
    if learner == "dqn":
        return dataclasses.replace(base, learning_starts=128, **short)
    if learner == "rainbow":
        return dataclasses.replace(with_rainbow(base), **short, learning_starts=128)
    return npvdqn.Config(env=suite_env.env, algo="ppo", seeds=seeds, **short,
                         **dict(suite_env.fields))


def main(env: tyro.conf.Positional[Literal[tuple(ENVS)]], steps: int = 20_000, seeds: int = 23,
         learners: tuple[Literal["dqn", "rainbow", "ppo"], ...] = ("dqn", "rainbow", "ppo")
         ) -> None:
    """Print, per learner, its steps/s (all seeds together), compile seconds and wall seconds."""
    for learner in learners:
        config = cell_config(env, learner, steps=steps, seeds=seeds)
        start = time.perf_counter()
        result = npvdqn.train(config, workers=1)
        print(f"{env} {learner} steps/s {result.summary['steps_per_second']:,.0f} compile "
              f"{result.summary['compile_seconds']:.1f} s wall {time.perf_counter() - start:.1f} s",
              flush=True)


if __name__ == "__main__":
    tyro.cli(main)
