"""Measures of finished runs, shared by the report and the figures.

Per-seed values read from an episodes table (seed, episode, return, …), the gridworld's
reference levels for "the final state", runs whose episodes are identical, and where the
variance propositions fail in a training log. Tables in, arrays out; nothing here trains.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import pandas as pd

from npvdqn.analysis.stats import censor, episodes_to_threshold, rolling_episodes_to_threshold
from npvdqn.analysis.stats import threshold as level_between
from npvdqn.config import Config
from npvdqn.envs import (
    discounted_optimal_return,
    optimal_return,
    random_policy_return,
)
from npvdqn.io.tables import RunResult

EPISODE_COLUMNS = ("seed", "episode", "step", "return", "length", "terminated")
"""What makes two runs' episodes the same (short_frac differs by construction between algos)."""


# ---- per-seed values -----------------------------------------------------------------------------

def short_discounts(config: Config) -> str:
    """The short heads' discounts as a label: `0.7`, or `0.9, 0.7` for several heads."""
    return ", ".join(f"{g:g}" for g in config.gamma_short)


def per_seed(episodes: pd.DataFrame, pick: Callable[[pd.DataFrame], float]) -> np.ndarray:
    """One value per seed, in seed order: `pick` applied to that seed's episodes."""
    return np.asarray([pick(group) for _, group in episodes.groupby("seed")], dtype=float)


def mean_after(episodes: pd.DataFrame, episode: int) -> np.ndarray:
    """Per seed: the mean training return over its episodes after `episode`."""
    return per_seed(episodes, lambda e: e.loc[e["episode"] > episode, "return"].mean())


def mean_window(episodes: pd.DataFrame, first: int, last: int) -> np.ndarray:
    """Per seed: the mean training return over episodes first..last."""
    return per_seed(episodes, lambda e: e.loc[e["episode"].between(first, last), "return"].mean())


def return_at(episodes: pd.DataFrame, episode: int) -> np.ndarray:
    """Per seed: the training return of one episode."""
    return mean_window(episodes, episode, episode)


def seed_returns(episodes: pd.DataFrame) -> list[np.ndarray]:
    """Each seed's training returns in episode order."""
    return [g.sort_values("episode")["return"].to_numpy() for _, g in episodes.groupby("seed")]


def episodes_to_level(episodes: pd.DataFrame, level: float, *,
                      window: int = 1) -> tuple[np.ndarray, int]:
    """Per seed: the first episode from which every later return (window 1) or every later
    mean of `window` consecutive returns is >= level; a seed that never stays there counts as
    its episodes + 1. Returns the values and how many seeds were censored so."""
    returns = seed_returns(episodes)
    reached = [episodes_to_threshold(r, level) if window == 1
               else rolling_episodes_to_threshold(r, level, window) for r in returns]
    return censor(reached, [len(r) for r in returns])


def fewest_episodes(episodes: pd.DataFrame) -> int:
    """The number of episodes of the seed that finished fewest."""
    return int(episodes.groupby("seed").size().min())


def most_episodes(episodes: pd.DataFrame) -> int:
    """The number of episodes of the seed that finished most."""
    return int(episodes.groupby("seed").size().max())


def return_curves(episodes: pd.DataFrame, last: int) -> np.ndarray:
    """[seeds, last]: each seed's returns of episodes 1..last (every seed must have them)."""
    table = episodes.pivot(index="seed", columns="episode", values="return")
    return table.loc[:, 1:last].to_numpy()


# ---- identical runs -----------------------------------------------------------------------------

def identical_episodes(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    """Whether two runs finished the same episodes with the same returns, lengths and steps."""
    columns = list(EPISODE_COLUMNS)
    return a[columns].reset_index(drop=True).equals(b[columns].reset_index(drop=True))


def identical_pairs(episodes: dict[str, pd.DataFrame]) -> list[tuple[str, str]]:
    """Each pair of named runs (in the given order) whose episodes are identical."""
    return matching_pairs(episodes, identical_episodes)


def same_run(a: RunResult, b: RunResult) -> bool:
    """Whether two runs are the same run: byte-identical episodes.csv and evals.csv (their
    SHA-256 in summary.json), so every episode and every evaluation agrees to the last bit."""
    def digests(run: RunResult) -> tuple:
        files = run.summary.get("files", {})
        return tuple(files.get(name, {}).get("sha256") for name in ("episodes.csv", "evals.csv"))

    found = digests(a)
    if None in found:  # a folder without the digests: compare the tables themselves
        return a.episodes.equals(b.episodes) and a.evals.equals(b.evals)
    return found == digests(b)


def equal_outcomes(a: RunResult, b: RunResult) -> bool:
    """Whether two runs finished the same episodes (returns, lengths, steps) and evaluations
    (returns, lengths): the same outcomes, though their training may differ."""
    def outcomes(run: RunResult) -> tuple[pd.DataFrame, pd.DataFrame]:
        return (run.episodes[["seed", "episode", "step", "return", "length"]]
                .reset_index(drop=True),
                run.evals[["seed", "step", "episode", "return", "length"]].reset_index(drop=True))

    (ea, va), (eb, vb) = outcomes(a), outcomes(b)
    return ea.equals(eb) and va.equals(vb)


def matching_pairs(runs: dict, match: Callable) -> list[tuple[str, str]]:
    """Each pair of named runs (in the given order) for which `match(a, b)` holds."""
    names = list(runs)
    return [(a, b) for i, a in enumerate(names) for b in names[i + 1:]
            if match(runs[a], runs[b])]


# ---- the gridworld's reference levels ------------------------------------------------------------

class FinalStateLine(NamedTuple):
    """A level "the final state" is read at: `fraction` of the way from the random policy's
    return to `target` (the γ-optimal plateau or the undiscounted optimum)."""

    target: str
    """`plateau` (the γ-optimal return, what a γ-learner can reach) or `optimum`."""
    fraction: float
    target_return: float
    level: float


def final_state_line(config: Config, target: str, fraction: float) -> FinalStateLine:
    """The level of one reading of "the final state" for a gridworld run's config."""
    params = config.grid_params
    targets = {"plateau": lambda: discounted_optimal_return(config.gamma, params),
               "optimum": lambda: optimal_return(params)}
    goal = targets[target]()
    return FinalStateLine(target, fraction, goal,
                          level_between(random_policy_return(params), goal, fraction))


# ---- where the variance propositions fail --------------------------------------------------------

VIOLATION_COLUMNS = ["run", "seed", "step", "updates", "var_short", "var_long", "excess"]


def violations(logs: dict[str, pd.DataFrame], short_column: str) -> pd.DataFrame:
    """Every logged point of the named training logs where Var under γ' > Var under γ.

    `updates` counts the seed's gradient updates up to that point (the log holds them per
    bin); `excess` is the size relative to the variances: (Var γ' − Var γ) / Var γ.
    """
    found = []
    for run, log in logs.items():
        if short_column not in log:
            continue
        log = log.sort_values(["seed", "step"])
        so_far = log.groupby("seed")["updates"].cumsum()
        bad = log[log[short_column] > log["target_var_long"]]  # a NaN compares False
        found.append(pd.DataFrame({
            "run": run, "seed": bad["seed"], "step": bad["step"], "updates": so_far[bad.index],
            "var_short": bad[short_column], "var_long": bad["target_var_long"],
            "excess": (bad[short_column] - bad["target_var_long"]) / bad["target_var_long"]}))
    table = pd.concat(found, ignore_index=True) if found else pd.DataFrame()
    return table.reindex(columns=VIOLATION_COLUMNS)


def distinct_events(table: pd.DataFrame) -> int:
    """Violations with their own numbers: runs that share a seed's initial networks and first
    minibatches log the very same point, which is one event however many runs repeat it."""
    return len(table.drop_duplicates(subset=["seed", "step", "var_short", "var_long"]))


def updates_before_holding(table: pd.DataFrame) -> int:
    """k: the most gradient updates at any violating point (0 if none), so the inequality
    holds at every logged point after the first k updates."""
    return int(table["updates"].max()) if len(table) else 0
