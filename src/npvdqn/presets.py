"""The paper's experiments as named sets of runs, in one place, and where they live on disk.

Each experiment maps run names to Configs with the paper's settings (the Config defaults:
100,000 steps, 10 seeds). `quick` shrinks a Config to a smoke-test budget that keeps the
algorithm and the real 7×7 grid. A reproduction stores run `r` of experiment `e` in `OUT/e/r/`;
`read_experiments` loads every finished run back, without training anything.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from npvdqn.config import Config
from npvdqn.results import RunResult, read_run

MANIFEST = "reproduce.json"
"""The reproduction's record in OUT: quick or full, provenance, wall times."""


@dataclass(frozen=True)
class Experiment:
    """Named runs that answer one of the paper's figures or questions together."""

    name: str
    description: str
    runs: dict[str, Config]


def _npv(env: str, **fields) -> Config:
    return Config(env=env, algo="npv", **fields)


EXPERIMENTS: dict[str, Experiment] = {
    "cartpole": Experiment(
        "cartpole", "Figure 4: CartPole, DQN against NPV-DQN (γ' = 0.7, paper rule, range)",
        {"dqn": Config(env="cartpole", algo="dqn"),
         "npv": _npv("cartpole", gamma_short=0.7, rule="paper", ambiguity="range")}),
    "gridworld": Experiment(
        "gridworld", "Figures 5–6: patrol gridworld, DQN against NPV-DQN γ' = 0.7 and 0.8",
        {"dqn": Config(env="gridworld", algo="dqn"),
         "npv-0.7": _npv("gridworld", gamma_short=0.7, rule="paper", ambiguity="range"),
         "npv-0.8": _npv("gridworld", gamma_short=0.8, rule="paper", ambiguity="range")}),
    "cartpole-literal": Experiment(
        "cartpole-literal", "Figure 4 again with the paper-literal time limit: a truncation "
        "is stored as a termination (Algorithm 2, PureJaxRL), DQN against NPV-DQN γ' = 0.7",
        {"dqn": Config(env="cartpole", algo="dqn", truncation_is_termination=True),
         "npv": _npv("cartpole", gamma_short=0.7, rule="paper", ambiguity="range",
                     truncation_is_termination=True)}),
    "selectors": Experiment(
        "selectors", "The alternative selectors of SPEC.md §2 (γ' = 0.7) on both test beds",
        {f"{env}-{variant}": _npv(env, gamma_short=0.7, **fields)
         for env in ("cartpole", "gridworld")
         for variant, fields in (("intent", {"rule": "intent", "ambiguity": "range"}),
                                 ("gap", {"rule": "paper", "ambiguity": "gap"}),
                                 ("intent-gap", {"rule": "intent", "ambiguity": "gap"}))}),
}


def quick(config: Config) -> Config:
    """A smoke-test budget: 2 seeds, 4,000 steps, gridworld episodes cut at 100 steps.

    Every preset then trains end to end in seconds; the grid itself (7×7, 20 goals) is kept.
    """
    return dataclasses.replace(config, seeds=2, steps=4_000, learning_starts=500,
                               eval_every=2_000, eval_episodes=2, log_every=500,
                               grid_max_steps=100)


def experiment_runs(experiment: Experiment, *, is_quick: bool) -> dict[str, Config]:
    """The experiment's run configs, shrunk by `quick` when asked."""
    return {name: quick(c) if is_quick else c for name, c in experiment.runs.items()}


def run_dir(out: Path, experiment: str, run: str) -> Path:
    return Path(out) / experiment / run


def is_complete(path: Path) -> bool:
    """Run folders are written atomically, so summary.json means the whole folder is there."""
    return (Path(path) / "summary.json").is_file()


def read_experiments(out: Path) -> dict[str, dict[str, RunResult]]:
    """Every finished run under `out`, by experiment then run name (presets' order)."""
    found: dict[str, dict[str, RunResult]] = {}
    for name, experiment in EXPERIMENTS.items():
        runs = {run: read_run(run_dir(out, name, run)) for run in experiment.runs
                if is_complete(run_dir(out, name, run))}
        if runs:
            found[name] = runs
    return found


def read_manifest(out: Path) -> dict | None:
    """OUT/reproduce.json, or None if this folder was not written by `reproduce`."""
    path = Path(out) / MANIFEST
    return json.loads(path.read_text()) if path.is_file() else None
