"""What both studies' reports read the same way (`analysis.study`, the core study, and
`analysis.powered`, the second): the greedy curves, the normalised score, the two per-seed
metrics, and the cells of their per-environment tables.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from npvdqn.analysis.markdown import number, table
from npvdqn.io.results import RunResult

METRICS = {"final": "final greedy score", "auc": "area under the greedy curve"}
"""The per-seed metrics: the last evaluation's mean score, and the mean over the evaluations."""

EpisodeScores = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (returns, lengths) -> scores


def greedy_curves(run: RunResult, episode_scores: EpisodeScores | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(evaluation steps [P], mean episode score per seed and evaluation [S, P]); an episode's
    score is its return, or `episode_scores(returns, lengths)` (`SuiteEnv.episode_scores`)."""
    evals = run.evals
    scores = evals["return"] if episode_scores is None else episode_scores(
        evals["return"].to_numpy(), evals["length"].to_numpy())
    table = evals.assign(score=scores).groupby(["seed", "step"])["score"].mean().unstack("step")
    return table.columns.to_numpy(), table.to_numpy()


def normalise(values, entry: dict) -> np.ndarray:
    """(s − random) / (best − random), with an environment's entry of normalisation.json."""
    return (np.asarray(values, dtype=float) - entry["random"]) / (entry["best"] - entry["random"])


def last_q(run: RunResult) -> float:
    """Q's mean predicted value of the taken actions in the last training bin, seed mean."""
    return float(run.train_log.groupby("seed")["q_mean_long"].last().mean())


def q_cell(run: RunResult, best: float) -> str:
    """`last_q`, marked ↑ when above the best return (no return can reach it where the rewards
    are never negative)."""
    q = last_q(run)
    return number(q) + (" ↑" if q > best else "")


def agent_cell(label: str, run: RunResult) -> str:
    """An agent's label, marked where its run diverged (summary.json's `divergence`)."""
    return label + (" (diverged)" if run.summary.get("divergence") else "")


def training_minutes(manifest: dict) -> float:
    """The training time of every run of a study record, summed, in minutes."""
    return sum(t["train_seconds"] for t in manifest.get("train_seconds", {}).values()) / 60


def run_seconds(folder: Path) -> tuple[int, float]:
    """(runs, seconds): every run folder under `folder` (a summary.json) and its compile and
    run seconds, summed. Read from the runs themselves, so it counts runs trained by a study
    call that was stopped before it wrote its record."""
    summaries = [json.loads(p.read_text()) for p in sorted(folder.rglob("summary.json"))]
    return len(summaries), sum(s["compile_seconds"] + s["run_seconds"] for s in summaries)


class EnvTable(NamedTuple):
    """One environment's part of a study's per-environment section."""

    heading: str
    paragraph: str
    header: list[str]
    rows: list[list[str]]


def per_env_section(intro: str, envs: Iterable[EnvTable]) -> list[str]:
    """`## Per environment`, its `intro`, then each environment's heading, paragraph and table."""
    lines = ["## Per environment", "", intro, ""]
    for env in envs:
        lines += [f"### {env.heading}", "", env.paragraph, "", *table(env.header, env.rows)]
    return lines


def sentence(text: str) -> str:
    """`text` with a capital first letter and a full stop."""
    return f"{text[:1].upper()}{text[1:]}."
