"""A run's tables from the trainer's arrays: `episodes.csv` (one row per finished training
episode), `evals.csv` (one row per greedy evaluation episode), `train_log.csv` (the update
metrics averaged per `log_every` steps, one column per metric and head), and `RunResult`, a run
held in memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pandas as pd

from npvdqn.config import Config
from npvdqn.core.actor_critic import PPO_SHARED_METRICS
from npvdqn.core.agent import HEAD_METRICS, SHARED_METRICS
from npvdqn.core.pqn_member import PQN_SHARED_METRICS, epsilon_at_vector_step
from npvdqn.core.schedules import epsilon_at

CSV_FILES = ("episodes.csv", "evals.csv", "train_log.csv")


EPISODE_FIELDS = {"return": "episode_return", "length": "episode_length",
                  "terminated": "terminated", "short_frac": "episode_short_frac",
                  "differ_frac": "episode_differ_frac"}
"""episodes.csv's columns after seed, episode and step: {column: the `StepRecord` field it
keeps of each finished episode} (TensorBoard's `episode/COLUMN` too)."""


EVAL_FIELDS = {"return": "eval_returns", "length": "eval_lengths"}
"""evals.csv's columns after seed, step and episode: {column: the `TrainOutput` field it keeps
of each greedy episode} (TensorBoard's `eval/COLUMN` too)."""


EPISODE_COLUMNS = ("seed", "episode", "step", *EPISODE_FIELDS)


EVAL_COLUMNS = ("seed", "step", "episode", *EVAL_FIELDS, "train_episodes")


@dataclass
class RunResult:
    """A finished run: its config, its tables and its summary."""

    config: Config
    episodes: pd.DataFrame
    evals: pd.DataFrame
    train_log: pd.DataFrame
    summary: dict
    meta: dict = field(default_factory=dict)


def episodes_table(config: Config, steps) -> pd.DataFrame:
    """One row per finished episode: seed, episode (1-based), step (global, 1-based), …"""
    done = np.asarray(steps.done)  # [S, T]
    seed_index, step_index = np.nonzero(done)
    episode = np.zeros_like(step_index)
    for s in range(done.shape[0]):
        mask = seed_index == s
        episode[mask] = np.arange(1, mask.sum() + 1)
    pick = (seed_index, step_index)
    return pd.DataFrame({
        "seed": np.asarray(config.seed_list)[seed_index],
        "episode": episode,
        "step": step_index + 1,
        **{column: _widened(np.asarray(getattr(steps, name))[pick])
           for column, name in EPISODE_FIELDS.items()},
    })


def _widened(values: np.ndarray) -> np.ndarray:
    """Floats as float64 (the CSVs' precision), other values as they are."""
    return values.astype(np.float64) if np.issubdtype(values.dtype, np.floating) else values


def evals_table(config: Config, output) -> pd.DataFrame:
    """One row per greedy evaluation episode: seed, step, episode (index in that evaluation)."""
    num_seeds, num_evals, num_episodes = np.shape(output.eval_returns)  # [S, P, E]
    done = np.asarray(output.steps.done)
    eval_steps = config.eval_every * np.arange(1, num_evals + 1)
    # Training episodes finished by each evaluation, to plot evaluations against episodes.
    finished = np.cumsum(done, axis=1)[:, eval_steps - 1]  # [S, P]
    s, p, e = np.meshgrid(np.arange(num_seeds), np.arange(num_evals), np.arange(num_episodes),
                          indexing="ij")
    return pd.DataFrame({
        "seed": np.asarray(config.seed_list)[s.ravel()],
        "step": eval_steps[p.ravel()],
        "episode": e.ravel(),
        **{column: _widened(np.asarray(getattr(output, name)).ravel())
           for column, name in EVAL_FIELDS.items()},
        "train_episodes": finished[s.ravel(), p.ravel()],
    })


def head_names(config: Config) -> tuple[str, ...]:
    """Column suffixes of the heads, long first: `long`, then `short` (one short head, the
    paper's) or `short1`, `short2`, … in the order of `gamma_short`."""
    short = len(config.gammas) - 1
    return ("long", *(("short",) if short == 1 else (f"short{i}" for i in range(1, short + 1))))


class MetricColumn(NamedTuple):
    """One metric of the train log: a field of `UpdateMetrics`, of one head or of all."""

    field: str
    head: str | None  # the head's name (`head_names`), or None for a shared metric
    index: int | None  # the head's index on the metric's last axis

    @property
    def name(self) -> str:
        """The train log's column: `FIELD_HEAD` (`loss_long`), or `FIELD`."""
        return self.field if self.head is None else f"{self.field}_{self.head}"

    @property
    def tag(self) -> str:
        """The TensorBoard tag: `FIELD/HEAD` (`loss/long`), or `FIELD`."""
        return self.field if self.head is None else f"{self.field}/{self.head}"

    def values(self, metrics) -> np.ndarray:
        """This column's values [..., T] from a metrics tree [..., T] or [..., T, H]."""
        values = np.asarray(getattr(metrics, self.field))
        return values if self.index is None else values[..., self.index]


def metric_columns(config: Config) -> list[MetricColumn]:
    """The train log's metrics in its column order, named from `UpdateMetrics`' own fields:
    each head's (`HEAD_METRICS`, head by head, long first), then the shared ones."""
    per_head = [MetricColumn(field, head, h) for h, head in enumerate(head_names(config))
                for field in HEAD_METRICS]
    shared = PPO_SHARED_METRICS if config.is_ppo else SHARED_METRICS  # PPOMetrics' own
    shared = PQN_SHARED_METRICS if config.is_pqn else shared  # PQNMetrics' own
    return [*per_head, *(MetricColumn(field, None, None) for field in shared)]


def train_log_table(config: Config, output) -> pd.DataFrame:
    """Training metrics averaged over bins of `log_every` steps (over the steps that updated)."""
    m = output.metrics
    updated = np.asarray(m.updated)  # [S, T]
    num_seeds, num_steps = updated.shape
    bin_index = np.arange(num_steps) // config.log_every
    num_bins = bin_index[-1] + 1
    columns = {column.name: column.values(m) for column in metric_columns(config)}  # [S, T]
    rows = []
    for s in range(num_seeds):
        counts = np.bincount(bin_index, weights=updated[s], minlength=num_bins)
        row = {"seed": np.full(num_bins, config.seed_list[s]),
               "step": np.minimum((np.arange(num_bins) + 1) * config.log_every, num_steps),
               "updates": counts.astype(np.int64)}
        for name, values in columns.items():
            sums = np.bincount(bin_index, weights=values[s] * updated[s], minlength=num_bins)
            with np.errstate(invalid="ignore", divide="ignore"):
                row[name] = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        rows.append(pd.DataFrame(row))
    table = pd.concat(rows, ignore_index=True)
    table["epsilon"] = epsilon_column(config, table["step"].to_numpy())
    return table


def epsilon_column(config: Config, steps: np.ndarray) -> np.ndarray:
    """ε after each 1-based step of `steps`; NaN for PPO, which samples its policy instead;
    PQN's of the vector step that made the step (a seed's transitions count its
    `pqn_num_envs` environments' steps)."""
    if config.is_ppo:
        return np.full(len(steps), np.nan)
    if config.is_pqn:
        return np.asarray(epsilon_at_vector_step(config, (steps - 1) // config.pqn_num_envs))
    return np.asarray(epsilon_at(config, steps - 1))


def train_log_columns(config: Config) -> tuple[str, ...]:
    return ("seed", "step", "updates", *(c.name for c in metric_columns(config)), "epsilon")
