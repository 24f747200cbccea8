"""The reproduction's figures, drawn from run folders on disk (PNG, matplotlib's Agg canvas).

Curves are the mean over seeds with a 95% bootstrap band (`stats.band`). Per-episode curves
use only the episodes that every seed finished, so each point averages the same seeds. The
paper's figure number is in the title where a figure answers one of its figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from npvdqn.analysis.stats import band, threshold
from npvdqn.envs import (
    PatrolGridParams,
    discounted_optimal_return,
    optimal_return,
    random_policy_return,
)
from npvdqn.presets import read_experiments
from npvdqn.results import RunResult

FIGURES_DIR = "figures"
STEP_BINS = 50
"""Points on the against-steps curves."""
GRID_WINDOWS = (("fig5", 1, 15), ("fig6", 15, 50))
"""The paper's gridworld figures: episodes 1–15 and 15–50."""


def label(run: str, result: RunResult) -> str:
    c = result.config
    if c.algo == "dqn":
        return f"{run}: DQN"
    return f"{run}: NPV-DQN γ'={c.gamma_short:g} ({c.rule}, {c.ambiguity})"


def episode_matrix(episodes: pd.DataFrame, column: str = "return") -> np.ndarray:
    """[seeds, episodes] of one column, truncated to the episodes that every seed finished."""
    table = episodes.pivot(index="seed", columns="episode", values=column)
    return table.dropna(axis=1).to_numpy()


def step_matrix(episodes: pd.DataFrame, steps: int, column: str = "return") -> tuple:
    """[seeds, bins] mean of `column` over the episodes that ended in each step bin.

    A bin where a seed finished no episode carries that seed's last value forward (its
    current performance); bins before every seed's first episode are dropped.
    """
    edges = np.linspace(0, steps, STEP_BINS + 1)
    binned = episodes.assign(bin=np.digitize(episodes["step"], edges[1:-1], right=True))
    table = binned.pivot_table(index="seed", columns="bin", values=column, aggfunc="mean")
    table = table.reindex(columns=range(STEP_BINS)).ffill(axis=1).dropna(axis=1)
    return edges[1:][table.columns.to_numpy()], table.to_numpy()


def _axes() -> Axes:
    """A fresh figure's axes; Figure (not pyplot) draws on Agg with no global state to close."""
    return Figure(figsize=(7, 4.2)).subplots()


def _curve(ax: Axes, x: np.ndarray, curves: np.ndarray, name: str) -> None:
    if curves.size == 0:
        return
    mean, low, high = band(curves)
    (line,) = ax.plot(x, mean, label=name, lw=1.4)
    ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, lw=0)


def _finish(ax: Axes, title: str, xlabel: str, ylabel: str, path: Path) -> Path:
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.figure.tight_layout()
    ax.figure.savefig(path, dpi=110)
    return path


def _seeds_note(runs: dict[str, RunResult]) -> str:
    seeds = sorted({r.config.seeds for r in runs.values()})
    return f"mean of {'/'.join(map(str, seeds))} seeds, 95% bootstrap band"


def _grid_references(ax: Axes, result: RunResult) -> None:
    c = result.config
    params = PatrolGridParams(half_width=c.grid_half_width, num_goals=c.grid_goals,
                              max_steps=c.grid_max_steps)
    best, rand = optimal_return(params), random_policy_return(params)
    ax.axhline(best, color="k", ls="--", lw=1, label=f"optimum {best:.1f}")
    ax.axhline(threshold(rand, best, 0.95), color="gray", ls=":", lw=1,
               label="95% of the way from random to optimum")
    # What a perfect learner of the γ-discounted objective scores (it need not be the optimum).
    discounted = discounted_optimal_return(c.gamma, params)
    if discounted != best:
        ax.axhline(discounted, color="tab:red", ls="-.", lw=1,
                   label=f"best policy for γ={c.gamma:g}: {discounted:.1f}")


def returns_by_episode(runs: dict[str, RunResult], path: Path, title: str,
                       window: tuple[int, int] | None = None) -> Path:
    """Training return per episode (optionally episodes window[0]..window[1])."""
    ax = _axes()
    for run, result in runs.items():
        curves = episode_matrix(result.episodes)
        x = np.arange(1, curves.shape[1] + 1)
        if window is not None:
            keep = (x >= window[0]) & (x <= window[1])
            x, curves = x[keep], curves[:, keep]
        _curve(ax, x, curves, label(run, result))
    if next(iter(runs.values())).config.env == "gridworld":
        _grid_references(ax, next(iter(runs.values())))
    return _finish(ax, f"{title}\n({_seeds_note(runs)})", "training episode", "return", path)


def returns_by_step(runs: dict[str, RunResult], path: Path, title: str) -> Path:
    """Training return against environment steps (episodes binned by the step they ended)."""
    ax = _axes()
    for run, result in runs.items():
        x, curves = step_matrix(result.episodes, result.config.steps)
        _curve(ax, x, curves, label(run, result))
    if next(iter(runs.values())).config.env == "gridworld":
        _grid_references(ax, next(iter(runs.values())))
    return _finish(ax, f"{title}\n({_seeds_note(runs)})", "environment step",
                   "return of episodes ending in the bin", path)


def greedy_evaluations(runs: dict[str, RunResult], path: Path, title: str) -> Path:
    """Greedy evaluation return: mean over an evaluation's episodes, then over seeds."""
    ax = _axes()
    for run, result in runs.items():
        table = result.evals.pivot_table(index="seed", columns="step", values="return",
                                         aggfunc="mean")
        _curve(ax, table.columns.to_numpy(), table.to_numpy(), label(run, result))
    return _finish(ax, f"{title}\n({_seeds_note(runs)})", "environment step",
                   "greedy evaluation return", path)


def short_selection(runs: dict[str, RunResult], path: Path, title: str) -> Path:
    """Per episode, the fraction of steps that took Q''s action (NPV runs only)."""
    ax = _axes()
    for run, result in runs.items():
        curves = episode_matrix(result.episodes, "short_frac")
        _curve(ax, np.arange(1, curves.shape[1] + 1), curves, label(run, result))
    ax.set_ylim(-0.02, 1.02)
    if any(r.config.env == "cartpole" and r.config.ambiguity == "range" for r in runs.values()):
        # SPEC.md §2: with two actions eq. 11's ratio is 0 for both nets whenever values differ.
        title += "\n(CartPole with the range ambiguity: Q' never acts, so its curve is flat 0)"
    return _finish(ax, title, "training episode", "fraction of steps acting on Q'", path)


def target_variances(runs: dict[str, RunResult], path: Path, title: str) -> Path:
    """Minibatch variance of the TD targets under γ (Q) and γ' (Q', and the same Q)."""
    fig = Figure(figsize=(4.2 * len(runs), 3.8))
    axes = fig.subplots(1, len(runs), squeeze=False)
    for ax, (run, result) in zip(axes[0], runs.items(), strict=True):
        log = result.train_log.dropna(subset=["target_var_long"])
        groups = log.groupby("step")
        columns = {"target_var_long": "Q, γ", "target_var_short_sameq": "same Q, γ'",
                   "target_var_short": "Q' own, γ'"}
        for column, name in columns.items():
            if column in log:
                values = groups[column].mean()
                ax.plot(values.index, values.to_numpy(), label=name, lw=1.4)
        ax.set_yscale("log")
        ax.set(title=label(run, result), xlabel="environment step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("TD-target variance (minibatch, mean over seeds)")
    fig.suptitle(f"{title} — Propositions 1–2")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _experiment_figures(name: str, runs: dict[str, RunResult], folder: Path) -> list[Path]:
    paths = [greedy_evaluations(runs, folder / f"{name}_greedy_eval.png",
                                f"{name}: greedy evaluation"),
             target_variances(runs, folder / f"{name}_target_variance.png", name)]
    npv = {run: r for run, r in runs.items() if r.config.algo == "npv"}
    if npv:
        paths.append(short_selection(npv, folder / f"{name}_short_selection.png",
                                     f"{name}: short-horizon selection rate"))
    return paths


def _paper_figures(name: str, runs: dict[str, RunResult], folder: Path) -> list[Path]:
    paths = []
    if name == "cartpole":
        paths.append(returns_by_episode(runs, folder / "fig4_cartpole_returns.png",
                                        "Fig. 4 — CartPole: return per episode"))
    if name == "gridworld":
        for fig, first, last in GRID_WINDOWS:
            paths.append(returns_by_episode(
                runs, folder / f"{fig}_gridworld_episodes_{first}-{last}.png",
                f"Fig. {fig[-1]} — gridworld: episodes {first}–{last}", (first, last)))
    if name in ("cartpole", "gridworld"):
        paths.append(returns_by_step(runs, folder / f"{name}_returns_by_step.png",
                                     f"{name}: training return against steps"))
    return paths


def plot(out: Path) -> list[Path]:
    """Draw every figure for the runs found under `out` into `out/figures/`; returns the paths."""
    folder = Path(out) / FIGURES_DIR
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, runs in read_experiments(out).items():
        paths += _paper_figures(name, runs, folder) + _experiment_figures(name, runs, folder)
    return paths
