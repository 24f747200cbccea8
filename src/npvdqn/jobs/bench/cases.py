"""What `npvdqn bench` times: the test beds, the variants and the two settings (`issue`,
`study`), each case's Config with evaluations off, and the plan of a round's cases."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

from npvdqn.config import PRESETS, Config
from npvdqn.experiments.presets import SUITES, powered_config
from npvdqn.runners.parallel import resolve_workers

BEDS = {"cartpole": (4, 2), "gridworld": (4, 4)}  # observation size, number of actions


VARIANTS = {"dqn": dict(algo="dqn"), "npv": dict(algo="npv", layout="separate"),
            "npv-shared": dict(algo="npv", layout="shared")}


# The DQN family's cost (gridworld, 10 seeds): heads H = 1, 2, 3, 5 in both layouts, and
# each DQN variant on NPV-DQN's two heads.
FAMILY = {
    **{f"H={h} {layout}": dict(algo="dqn" if h == 1 else "npv", layout=layout,
                               gamma_short=(0.9, 0.8, 0.7, 0.6)[: h - 1] or (0.7,))
       for h in (1, 2, 3, 5) for layout in ("separate", "shared")},
    "npv per": dict(algo="npv", per=True),
    "npv n-step 3": dict(algo="npv", n_step=3),
    "npv dueling": dict(algo="npv", dueling=True),
    "npv c51": dict(algo="npv", distributional="c51"),
    "npv qr": dict(algo="npv", distributional="qr"),
    "npv noisy": dict(algo="npv", noisy=True),
    "npv rainbow": dict(algo="npv", **PRESETS["rainbow"]),
    "npv growing gamma": dict(algo="npv", gamma_schedule="growing"),
}


ISSUE_LEARNING_STARTS = 1_000


STUDY_AGENTS = ("dqn", "npv")  # presets.POWERED_AGENTS: DQN, and NPV-DQN (shared, intent, gap)


def evaluations_off(steps: int) -> dict:
    """The Config fields of as few evaluations as Config allows: one greedy episode per seed,
    at the end. Evaluations draw from their own keys (`runners.base.eval_period_keys`), so
    training is the same with any of them; tests/test_bench.py checks it."""
    return {"eval_every": steps, "eval_episodes": 1}


def timed_config(settings: str, bed: str, variant: str, seeds: int, steps: int) -> Config:
    """The config of one npvdqn row: `issue` (Config's defaults, learning from step 1,000, the
    variant's fields) or `study` (CartPole in the second study's settings, its agent's fields),
    evaluations off as far as Config allows."""
    if settings == "study":
        cartpole = next(env for env in SUITES["powered"] if env.name == "cartpole")
        study = powered_config(cartpole, variant, {"steps": steps}, seed=0, seeds=seeds)
        return dataclasses.replace(study, **evaluations_off(steps))
    return Config(env=bed, seeds=seeds, steps=steps, learning_starts=ISSUE_LEARNING_STARTS,
                  **evaluations_off(steps), **(VARIANTS.get(variant) or FAMILY[variant]))


class Case(NamedTuple):
    """One npvdqn row to time: its labels, the processes it trains in and its config."""

    settings: str
    bed: str
    variant: str
    seeds: int
    workers: int  # as asked (0: one per core)
    processes: int  # as resolved
    config: Config


def plan_cases(*, steps: int, quick: bool, family: bool, study: bool, workers: int
               ) -> list[Case]:
    """Every npvdqn row of a round; a ConfigError (bad steps or workers) before any timing.

    1 seed in one process; 10 seeds in one process and, where that is more than one, over
    the worker processes (a run of few steps in all trains in one process,
    runners.parallel.AUTO_MIN_TOTAL_STEPS).
    """
    beds, variants, seed_counts = tuple(BEDS), tuple(VARIANTS), (1, 10)
    family_cases, study_agents = (tuple(FAMILY) if family else ()), STUDY_AGENTS
    if quick:
        beds, variants, seed_counts = ("cartpole",), ("dqn", "npv"), (10,)
        family_cases = ("H=3 separate",) if family else ()
        study_agents = ("dqn",)
    processes = resolve_workers(workers, 10, 10 * steps)
    ten_seeds = (1, workers) if processes > 1 else (1,)
    labels = [("issue", bed, variant, seeds, case_workers)
              for bed in beds for variant in variants for seeds in seed_counts
              for case_workers in ((1,) if seeds == 1 else ten_seeds)]
    labels += [("issue", "gridworld", name, 10, case_workers) for name in family_cases
               for case_workers in ten_seeds]
    if study:
        labels += [("study", "cartpole", agent, seeds, case_workers)
                   for agent in study_agents for seeds in seed_counts
                   for case_workers in ((1,) if seeds == 1 else ten_seeds)]
    cases = []
    for settings, bed, variant, seeds, case_workers in labels:
        config = timed_config(settings, bed, variant, seeds, steps)
        cases.append(Case(settings, bed, variant, seeds, case_workers,
                          resolve_workers(case_workers, seeds, seeds * steps), config))
    return cases
