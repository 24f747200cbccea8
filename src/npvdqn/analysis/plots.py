"""The reproduction's figures, drawn from run folders on disk (PNG, matplotlib's Agg canvas).

Curves are the mean over seeds with a 95% bootstrap band (`stats.band`). Per-episode curves
use only the episodes that every seed finished, so each point averages every seed; the caption
says up to which episode that is and how far the longest seed went. Runs whose episodes are
identical are said to be so, and the second is drawn dashed on top of the first. The paper's
figure number is in the title where a figure answers one of its figures.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, MaxNLocator

from npvdqn.analysis import measures
from npvdqn.analysis.stats import band
from npvdqn.experiments.presets import read_experiments
from npvdqn.io.tables import RunResult

FIGURES_DIR = "figures"
STEP_BINS = 50
"""Points on the against-steps curves."""
GRID_WINDOWS = (("fig5", 1, 15), ("fig6", 15, 50))
"""The paper's gridworld figures: episodes 1–15 and 15–50."""
FIG4_EPISODES = (60, 150)
"""The episodes the paper's text reads Fig. 4 at (gains after the 60th, a dip after the 150th)."""
FIG4_ZOOM = 200
"""The last episode of Fig. 4's second panel, where the paper's episodes lie."""
CARTPOLE_EXPERIMENTS = ("cartpole", "cartpole-literal")
"""The experiments drawn as Fig. 4 (the second stores a truncation as a termination)."""
SELECTOR_BASELINES = {"cartpole": ("cartpole", ("dqn", "npv")),
                      "gridworld": ("gridworld", ("dqn", "npv-0.7"))}
"""Per bed: the experiment and runs (DQN, the paper's NPV-DQN) drawn beside the selectors."""

Runs = dict[str, RunResult]


def label(run: str, result: RunResult) -> str:
    c = result.config
    if c.algo == "dqn":
        return f"{run}: DQN"
    return f"{run}: NPV-DQN γ'={measures.short_discounts(c)} ({c.rule}, {c.ambiguity})"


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


# ---- notes every figure carries -------------------------------------------------------------

def dashed_runs(runs: Runs) -> set[str]:
    """The runs identical to one drawn before them: drawn dashed, so both lines show."""
    return {b for _, b in measures.identical_pairs({r: res.episodes for r, res in runs.items()})}


def identical_note(runs: Runs) -> str:
    pairs = measures.identical_pairs({r: res.episodes for r, res in runs.items()})
    return "".join(f"\n{b} is identical to {a} episode for episode (dashed, on top)"
                   for a, b in pairs)


def seeds_note(runs: Runs) -> str:
    seeds = sorted({r.config.seeds for r in runs.values()})
    return f"mean of {'/'.join(map(str, seeds))} seeds, 95% bootstrap band"


def coverage_note(runs: Runs) -> str:
    """How many seeds each plotted episode averages, and where the curves stop."""
    stops = sorted({measures.fewest_episodes(r.episodes) for r in runs.values()})
    most = max(measures.most_episodes(r.episodes) for r in runs.values())
    seeds = sorted({r.config.seeds for r in runs.values()})
    return (f"every point averages all {'/'.join(map(str, seeds))} seeds, so the curves stop at "
            f"episode {'/'.join(map(str, stops))}, the fewest any seed finished (the longest "
            f"seed ran {most})")


# ---- drawing on one panel -------------------------------------------------------------------

def _axes() -> Axes:
    """A fresh figure's axes; Figure (not pyplot) draws on Agg with no global state to close."""
    return Figure(figsize=(7, 4.2)).subplots()


def _panels(count: int, width: float = 6.0) -> list[Axes]:
    return list(Figure(figsize=(width * count, 4.6)).subplots(1, count, squeeze=False)[0])


def _curve(ax: Axes, x: np.ndarray, curves: np.ndarray, name: str, dashed: bool) -> None:
    if curves.size == 0:
        return
    mean, low, high = band(curves)
    (line,) = ax.plot(x, mean, label=name, lw=1.4, ls="--" if dashed else "-")
    ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, lw=0)


def _style(ax: Axes, title: str, xlabel: str, ylabel: str) -> None:
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def save_figure(fig: Figure, path: Path) -> Path:
    """`fig` laid out and written to `path` (PNG, 110 dpi); `path`."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def figures_folder(out: Path) -> Path:
    """OUT/figures/, made if it is not there."""
    folder = Path(out) / FIGURES_DIR
    folder.mkdir(parents=True, exist_ok=True)
    return folder


Curve = tuple[str, np.ndarray, np.ndarray]  # (label, x, y)


def _thousands(value: float, _position=None) -> str:
    return f"{value / 1000:g}k" if abs(value) >= 1000 else f"{value:g}"


def curve_panels(panels: list[tuple[str, list[Curve]]], path: Path, *, xlabel: str,
                 ylabel: str) -> Path:
    """One panel per (title, curves), three to a row, each curve a line; the legend on the
    first panel (the studies' per-environment greedy curves)."""
    columns = max(1, min(3, len(panels)))
    rows = max(1, -(-len(panels) // columns))
    fig = Figure(figsize=(5 * columns, 3.3 * rows))
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax, (title, curves) in zip(axes, panels, strict=False):
        for name, x, y in curves:
            ax.plot(x, y, lw=1.2, label=name)
        ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
        ax.xaxis.set_major_locator(MaxNLocator(5))  # long step counts: "200k", not overlapping
        ax.xaxis.set_major_formatter(FuncFormatter(_thousands))
        ax.grid(alpha=0.3)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    axes[0].legend(fontsize=6)
    return save_figure(fig, path)


def _grid_references(ax: Axes, result: RunResult) -> None:
    """The gridworld's reference levels (dynamic programming): where "the final state" is read."""
    c = result.config
    optimum = measures.final_state_line(c, "optimum", 0.95)
    plateau = measures.final_state_line(c, "plateau", 0.95)
    ax.axhline(optimum.target_return, color="k", ls="--", lw=1,
               label=f"optimum {optimum.target_return:.1f}")
    ax.axhline(optimum.level, color="gray", ls=":", lw=1,
               label=f"95% random→optimum {optimum.level:.0f} (paper's literal line)")
    ax.axhline(plateau.target_return, color="tab:red", ls="-.", lw=1,
               label=f"best policy for γ={c.gamma:g}: {plateau.target_return:.1f}")
    ax.axhline(plateau.level, color="tab:red", ls=":", lw=1,
               label=f"95% random→γ-optimal {plateau.level:.0f} (claim 2, primary)")


def draw_returns_by_episode(ax: Axes, runs: Runs, window: tuple[int, int] | None = None) -> None:
    """Training return per episode (optionally episodes window[0]..window[1])."""
    dashed = dashed_runs(runs)
    for run, result in runs.items():
        curves = episode_matrix(result.episodes)
        x = np.arange(1, curves.shape[1] + 1)
        if window is not None:
            keep = (x >= window[0]) & (x <= window[1])
            x, curves = x[keep], curves[:, keep]
        _curve(ax, x, curves, label(run, result), run in dashed)
    first = next(iter(runs.values()))
    if first.config.env == "gridworld":
        _grid_references(ax, first)


def draw_greedy_evaluations(ax: Axes, runs: Runs) -> None:
    """Greedy evaluation return: mean over an evaluation's episodes, then over seeds."""
    dashed = dashed_runs(runs)
    for run, result in runs.items():
        table = result.evals.pivot_table(index="seed", columns="step", values="return",
                                         aggfunc="mean")
        _curve(ax, table.columns.to_numpy(), table.to_numpy(), label(run, result), run in dashed)


def draw_short_selection(ax: Axes, runs: Runs) -> None:
    """Per episode, the fraction of steps that took Q''s action."""
    dashed = dashed_runs(runs)
    for run, result in runs.items():
        curves = episode_matrix(result.episodes, "short_frac")
        _curve(ax, np.arange(1, curves.shape[1] + 1), curves, label(run, result), run in dashed)
    ax.set_ylim(-0.02, 1.02)


# ---- whole figures -------------------------------------------------------------------------------

def returns_by_episode(runs: Runs, path: Path, title: str,
                       window: tuple[int, int] | None = None) -> Path:
    ax = _axes()
    draw_returns_by_episode(ax, runs, window)
    _style(ax, f"{title}\n({seeds_note(runs)}){identical_note(runs)}", "training episode",
           "return")
    return save_figure(ax.figure, path)


def fig4(runs: Runs, path: Path, title: str) -> Path:
    """Fig. 4: every episode, and episodes 1–FIG4_ZOOM where the paper's episodes lie."""
    whole, zoom = _panels(2)
    draw_returns_by_episode(whole, runs)
    draw_returns_by_episode(zoom, runs, (1, FIG4_ZOOM))
    for episode in FIG4_EPISODES:
        zoom.axvline(episode, color="k", ls=":", lw=1)
        zoom.annotate(f"paper: episode {episode}", (episode, 0), xycoords=("data", "axes fraction"),
                      xytext=(3, 4), textcoords="offset points", fontsize=7)
    _style(whole, "every episode", "training episode", "return")
    _style(zoom, f"episodes 1–{FIG4_ZOOM}", "training episode", "return")
    fig = whole.figure
    fig.suptitle(f"{title} ({seeds_note(runs)})\n{coverage_note(runs)}{identical_note(runs)}",
                 fontsize=9)
    return save_figure(fig, path)


def returns_by_step(runs: Runs, path: Path, title: str) -> Path:
    """Training return against environment steps (episodes binned by the step they ended)."""
    ax = _axes()
    dashed = dashed_runs(runs)
    for run, result in runs.items():
        x, curves = step_matrix(result.episodes, result.config.steps)
        _curve(ax, x, curves, label(run, result), run in dashed)
    first = next(iter(runs.values()))
    if first.config.env == "gridworld":
        _grid_references(ax, first)
    _style(ax, f"{title}\n({seeds_note(runs)}){identical_note(runs)}", "environment step",
           "return of episodes ending in the bin")
    return save_figure(ax.figure, path)


def greedy_evaluations(runs: Runs, path: Path, title: str) -> Path:
    ax = _axes()
    draw_greedy_evaluations(ax, runs)
    _style(ax, f"{title}\n({seeds_note(runs)}){identical_note(runs)}", "environment step",
           "greedy evaluation return")
    return save_figure(ax.figure, path)


def short_selection(runs: Runs, path: Path, title: str) -> Path:
    """Per episode, the fraction of steps that took Q''s action (NPV runs only)."""
    ax = _axes()
    draw_short_selection(ax, runs)
    if any(r.config.env == "cartpole" and r.config.ambiguity == "range" for r in runs.values()):
        # With two actions eq. 11's ratio is 0 for both nets whenever values differ
        # (docs/decisions.md).
        title += "\n(CartPole with the range ambiguity: Q' never acts, so its curve is flat 0)"
    _style(ax, title, "training episode", "fraction of steps acting on Q'")
    return save_figure(ax.figure, path)


def target_variances(runs: Runs, path: Path, title: str) -> Path:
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
        _style(ax, label(run, result), "environment step", "")
    axes[0][0].set_ylabel("TD-target variance (minibatch, mean over seeds)")
    fig.suptitle(f"{title} — Propositions 1–2")
    return save_figure(fig, path)


def per_bed(runs_by_bed: dict[str, Runs], draw: Callable[[Axes, Runs], None], path: Path,
            title: str, ylabel: str, xlabel: str) -> Path:
    """One panel per test bed (their returns live on different scales)."""
    axes = _panels(len(runs_by_bed), width=6.5)
    for ax, (bed, runs) in zip(axes, runs_by_bed.items(), strict=True):
        draw(ax, runs)
        _style(ax, f"{bed} ({seeds_note(runs)}){identical_note(runs)}", xlabel, ylabel)
    axes[0].figure.suptitle(title)
    return save_figure(axes[0].figure, path)


def selector_runs(experiments: dict[str, Runs], *, with_dqn: bool) -> dict[str, Runs]:
    """Per bed: the baselines of SELECTOR_BASELINES found (DQN only `with_dqn`), then the
    selector variants on that bed."""
    by_bed: dict[str, Runs] = {}
    for bed, (experiment, names) in SELECTOR_BASELINES.items():
        found = experiments.get(experiment, {})
        runs = {f"{experiment}/{n}": found[n] for n in names if n in found
                and (with_dqn or found[n].config.algo == "npv")}
        runs |= {f"selectors/{n}": r for n, r in experiments.get("selectors", {}).items()
                 if r.config.env == bed}
        if runs:
            by_bed[bed] = runs
    return by_bed


def selector_figures(experiments: dict[str, Runs], folder: Path) -> list[Path]:
    """The selectors' greedy returns beside DQN and the paper's NPV-DQN, and how often Q' acts,
    one panel per bed."""
    if "selectors" not in experiments:
        return []
    return [
        per_bed(selector_runs(experiments, with_dqn=True), draw_greedy_evaluations,
                folder / "selectors_greedy_eval.png",
                "selectors: greedy evaluation, beside DQN and the paper's NPV-DQN",
                "greedy evaluation return", "environment step"),
        per_bed(selector_runs(experiments, with_dqn=False), draw_short_selection,
                folder / "selectors_short_selection.png",
                "selectors: share of steps acting on Q' (DQN has no Q'; the paper's rule "
                "beside them)", "fraction of steps acting on Q'", "training episode"),
        target_variances(experiments["selectors"], folder / "selectors_target_variance.png",
                         "selectors"),
    ]


def _experiment_figures(name: str, runs: Runs, folder: Path) -> list[Path]:
    paths = [greedy_evaluations(runs, folder / f"{name}_greedy_eval.png",
                                f"{name}: greedy evaluation"),
             target_variances(runs, folder / f"{name}_target_variance.png", name)]
    npv = {run: r for run, r in runs.items() if r.config.algo == "npv"}
    if npv:
        paths.append(short_selection(npv, folder / f"{name}_short_selection.png",
                                     f"{name}: short-horizon selection rate"))
    return paths


def _paper_figures(name: str, runs: Runs, folder: Path) -> list[Path]:
    paths = []
    if name in CARTPOLE_EXPERIMENTS:
        paths.append(fig4(runs, folder / f"fig4_{name}_returns.png",
                          f"Fig. 4 — {name}: return per episode"))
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
    folder = figures_folder(out)
    experiments = read_experiments(out)
    paths = []
    for name, runs in experiments.items():
        paths += _paper_figures(name, runs, folder)
        if name != "selectors":
            paths += _experiment_figures(name, runs, folder)
    return paths + selector_figures(experiments, folder)
