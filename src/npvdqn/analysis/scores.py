"""What every study's report reads the same way (the study engine, `analysis.spec_report`):
the greedy curves, the normalised score, the two per-seed metrics, the Q bound, and the cells
of the per-environment and leave-one-out tables.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from npvdqn.analysis import stats
from npvdqn.analysis.markdown import interval, number, table
from npvdqn.io.tables import RunResult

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


def seed_scores(run: RunResult, env, normalisation: dict) -> dict[str, np.ndarray]:
    """{"final": [S], "auc": [S]}: the normalised metrics of each seed, in seed order; `env`
    (a `SuiteEnv` or a spec's `EnvSpec`) names its normalisation entry and scores an episode
    (its return or its speed, `episode_scores`)."""
    _, curves = greedy_curves(run, env.episode_scores)
    normalised = normalise(curves, normalisation[env.name])
    return {"final": normalised[:, -1], "auc": normalised.mean(axis=1)}


def last_q(run: RunResult) -> float:
    """Q's mean predicted value of the taken actions in the last training bin, seed mean."""
    return float(run.train_log.groupby("seed")["q_mean_long"].last().mean())


class QBound(NamedTuple):
    """An upper bound on every discounted return of an environment, and why it holds."""

    value: float
    why: str


def q_bound(max_reward: float | None, gamma: float, *, once: bool = False) -> QBound | None:
    """The bound on Q that the rewards give: with every reward ≤ r ≤ 0, a return is at most its
    first reward, so Q ≤ r; with one positive reward of at most r an episode and the others
    ≤ 0, Q ≤ r; otherwise Σ γ^t r = r / (1 − γ). None where the largest reward is unknown."""
    if max_reward is None:
        return None
    if max_reward <= 0:
        return QBound(max_reward, f"every reward ≤ {max_reward:g}")
    if once:
        return QBound(max_reward, f"one reward ≤ {max_reward:g} an episode, the others ≤ 0")
    return QBound(max_reward / (1 - gamma), f"1/(1−γ) × {max_reward:g}, γ = {gamma:g}")


def q_cell(run: RunResult, bound: QBound | None) -> str:
    """`last_q`, marked ↑ when above `bound` (no discounted return can reach it)."""
    q = last_q(run)
    return number(q) + (" ↑" if bound is not None and q > bound.value else "")


def q_bound_sentence(bound: QBound | None) -> str:
    """What the per-environment paragraph says of the Q bound."""
    if bound is None:
        return "Q bound: none known (no ↑ marks)."
    return f"Q ≤ {number(bound.value)} ({bound.why})."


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


LEAVE_ONE_OUT_INTRO = (
    "Leave one environment out: each hypothesis's D over its environments but one, "
    "with its 95% interval, for each environment left out in turn (`all`: none left out). A "
    "verdict that holds only with one environment in rests on that environment.")


def leave_one_out_rows(key: str, pair: str, envs: list[str], everything: dict,
                       without: dict) -> list[list[str]]:
    """The leave-one-out table's rows of one hypothesis: D over all environments, then without
    each; `everything` and `without` map each metric to its interval, and to one per env."""
    def cell(i: stats.Interval) -> str:
        return interval(i, 3) if np.isfinite(i.estimate) else "—"

    metrics = list(everything)
    rows = [[key, pair, "all", *(cell(everything[m]) for m in metrics)]]
    rows += [[key, pair, env, *(cell(without[m][i]) for m in metrics)]
             for i, env in enumerate(envs)]
    return rows
