"""report.md: each claim of SPEC.md §4 against the data, with intervals, tests and a verdict.

Every number in the report is computed here from the run folders and reproduce.json; the only
numbers in the text are the paper's own words and the claims' definitions (episode 60,
episodes 1–15 and 15–50, the 90/95/99% thresholds). One seed is one sample.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from npvdqn.analysis.stats import (
    ALPHA,
    Comparison,
    Interval,
    censor,
    compare,
    episodes_to_threshold,
    ratio_of_means_ci,
    threshold,
)
from npvdqn.config import Config
from npvdqn.envs import (
    PatrolGridParams,
    discounted_optimal_return,
    optimal_return,
    random_policy_return,
)
from npvdqn.presets import EXPERIMENTS, quick, read_experiments, read_manifest
from npvdqn.results import RunResult

REPORT = "report.md"
THRESHOLD_FRACTIONS = (0.90, 0.95, 0.99)
PRIMARY_FRACTION = 0.95


@dataclass(frozen=True)
class Row:
    """One line of the claims table."""

    claim: str
    words: str
    measure: str
    subject: str
    baseline: str
    comparison: Comparison | None = None
    notes: str = ""
    verdict: str = ""
    """Set for rows that are not a two-group comparison (the propositions)."""


def _fmt(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.4g}"


def _interval(i: Interval) -> str:
    return f"{_fmt(i.estimate)} [{_fmt(i.low)}, {_fmt(i.high)}]"


def _p(p: float) -> str:
    return "n/a" if not np.isfinite(p) else f"{p:.3g}"


# ---- per-seed measures -------------------------------------------------------------------------

def per_seed(result: RunResult, pick: Callable[[pd.DataFrame], float]) -> np.ndarray:
    return np.asarray([pick(group) for _, group in result.episodes.groupby("seed")], dtype=float)


def mean_after(result: RunResult, episode: int) -> np.ndarray:
    """Per seed: the mean training return over its episodes after `episode`."""
    return per_seed(result, lambda e: e.loc[e["episode"] > episode, "return"].mean())


def mean_window(result: RunResult, first: int, last: int) -> np.ndarray:
    """Per seed: the mean training return over episodes first..last."""
    return per_seed(result, lambda e: e.loc[e["episode"].between(first, last), "return"].mean())


def return_at(result: RunResult, episode: int) -> np.ndarray:
    return mean_window(result, episode, episode)


def grid_params(config: Config) -> PatrolGridParams:
    return PatrolGridParams(half_width=config.grid_half_width, num_goals=config.grid_goals,
                            max_steps=config.grid_max_steps)


def grid_threshold(config: Config, fraction: float) -> float:
    params = grid_params(config)
    return threshold(random_policy_return(params), optimal_return(params), fraction)


def episodes_to_final(result: RunResult, fraction: float) -> tuple[np.ndarray, int]:
    """Per seed: episodes to the final state (censored at episodes + 1), and how many censored."""
    level = grid_threshold(result.config, fraction)
    groups = [g.sort_values("episode")["return"].to_numpy()
              for _, g in result.episodes.groupby("seed")]
    reached = [episodes_to_threshold(g, level) for g in groups]
    return censor(reached, [len(g) for g in groups])


def common_last_episode(runs: list[RunResult], cap: int) -> int:
    """min(cap, the fewest episodes any seed of these runs finished)."""
    return min(cap, *(int(r.episodes.groupby("seed").size().min()) for r in runs))


# ---- the claims ---------------------------------------------------------------------------------

def cartpole_rows(runs: dict[str, RunResult]) -> list[Row]:
    npv, dqn = mean_after(runs["npv"], 60), mean_after(runs["dqn"], 60)
    ratio = ratio_of_means_ci(npv, dqn)
    return [Row("1", "“the sum of the rewards is getting gradually higher after the 60th "
                "episode, leading to a 60% increase over the original DQN” (Fig. 4)",
                "per seed: mean training return over its episodes 61..end",
                "NPV-DQN γ'=0.7", "DQN", compare(npv, dqn, direction=1),
                f"ratio NPV/DQN of the means: {_interval(ratio)} (paper: 1.6)")]


def final_state_rows(runs: dict[str, RunResult]) -> list[Row]:
    rows = []
    for fraction in THRESHOLD_FRACTIONS:
        level = grid_threshold(runs["dqn"].config, fraction)
        dqn, dqn_cens = episodes_to_final(runs["dqn"], fraction)
        for name in ("npv-0.7", "npv-0.8"):
            npv, npv_cens = episodes_to_final(runs[name], fraction)
            primary = " (primary)" if fraction == PRIMARY_FRACTION else ""
            comparison = compare(npv, dqn, direction=-1)
            notes = (f"censored (never reached; counted as episodes + 1): NPV {npv_cens}/"
                     f"{len(npv)}, DQN {dqn_cens}/{len(dqn)}")
            if npv_cens == len(npv) and dqn_cens == len(dqn):
                # Nothing reached the final state: the numbers are censoring values alone (how
                # many episodes each run had), so no difference between them is about the claim.
                comparison = dataclasses.replace(comparison, verdict="not supported")
                notes += "; no seed of either reached it, so the test compares episode counts"
            rows.append(Row(
                f"2{primary}", "“reaches the final state after 35 episodes instead of 45” "
                "(Figs. 5–6; claimed: NPV fewer)",
                f"per seed: first episode from which every later training return is >= "
                f"{fraction:.0%} of the way from random to optimum ({_fmt(level)})",
                f"NPV-DQN γ'={runs[name].config.gamma_short:g}", "DQN", comparison, notes))
    return rows


def gridworld_curve_rows(runs: dict[str, RunResult]) -> list[Row]:
    dqn, npv7, npv8 = runs["dqn"], runs["npv-0.7"], runs["npv-0.8"]
    last = common_last_episode([dqn, npv7, npv8], 50)
    words = "“γ' = 0.8 is a bit behind DQN at episode 15 and better before and after” (Fig. 5–6)"
    fast = "“NPV-DQN learns faster” (Figs. 5–6)"
    return [
        Row("3", words, "per seed: training return of episode 15", "NPV-DQN γ'=0.8", "DQN",
            compare(return_at(npv8, 15), return_at(dqn, 15), direction=-1)),
        Row("3", words, f"per seed: mean training return over episodes 1–{last}",
            "NPV-DQN γ'=0.8", "DQN",
            compare(mean_window(npv8, 1, last), mean_window(dqn, 1, last), direction=1)),
        Row("4", fast, "per seed: mean training return over episodes 1–15", "NPV-DQN γ'=0.7",
            "DQN", compare(mean_window(npv7, 1, 15), mean_window(dqn, 1, 15), direction=1)),
        Row("4", fast, f"per seed: mean training return over episodes 15–{last}",
            "NPV-DQN γ'=0.7", "DQN",
            compare(mean_window(npv7, 15, last), mean_window(dqn, 15, last), direction=1)),
    ]


def variance_points(runs: list[RunResult], short_column: str) -> tuple[int, int]:
    """(points where Var under γ' <= Var under γ, logged points) over seeds × bins of runs."""
    held = total = 0
    for result in runs:
        log = result.train_log
        if short_column not in log:
            continue
        both = log[[short_column, "target_var_long"]].dropna()
        held += int((both[short_column] <= both["target_var_long"]).sum())
        total += len(both)
    return held, total


PROPOSITION = {"cartpole": "Prop. 1: rewards all >= 0 (CartPole: +1 per step)",
               "gridworld": "Prop. 2: rewards all <= 0 (gridworld: −distance to the goal)"}


def proposition_rows(experiments: dict[str, dict[str, RunResult]]) -> list[Row]:
    rows = []
    for bed, words in PROPOSITION.items():
        runs = [r for exp in experiments.values() for r in exp.values() if r.config.env == bed]
        for column, which in (("target_var_short_sameq", "the same target Q̂ (exact object)"),
                              ("target_var_short", "Q' with its own target Q̂' (NPV runs)")):
            held, total = variance_points(runs, column)
            if total == 0:
                continue
            rows.append(Row(
                "5", f"“the variance of the TD target is no larger under γ' < γ” — {words}",
                f"{bed}: share of logged points (seed × bin, all {bed} runs) where "
                f"Var[r + γ'·max Q(s')] <= Var[r + γ·max Q(s')], with {which}",
                f"{held}/{total} points ({held / total:.1%})", "",
                notes=f"fails at {total - held} points",
                verdict="supported" if held == total else "contradicted"))
    return rows


def claim_rows(experiments: dict[str, dict[str, RunResult]]) -> tuple[list[Row], list[str]]:
    """The rows that the runs present allow, and a note for each claim they do not."""
    rows, missing = [], []
    if "cartpole" in experiments and {"dqn", "npv"} <= set(experiments["cartpole"]):
        rows += cartpole_rows(experiments["cartpole"])
    else:
        missing.append("claim 1 (experiment `cartpole` not run)")
    grid = experiments.get("gridworld", {})
    if {"dqn", "npv-0.7", "npv-0.8"} <= set(grid):
        rows += final_state_rows(grid) + gridworld_curve_rows(grid)
    else:
        missing.append("claims 2–4 (experiment `gridworld` not run)")
    rows += proposition_rows(experiments)
    return rows, missing


# ---- rendering ---------------------------------------------------------------------------------

def _table(header: list[str], lines: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(cell.replace("|", "\\|") for cell in line) + " |"
                  for line in lines]


def _row_cells(row: Row) -> list[str]:
    c = row.comparison
    if c is None:
        return [row.claim, row.words, row.measure, row.subject, "—", "—", "—", "—", "—", "—",
                row.verdict, row.notes]
    return [row.claim, row.words, row.measure,
            f"{row.subject}: {_interval(c.mean_x)}", f"{row.baseline}: {_interval(c.mean_y)}",
            _interval(c.iqm_x), _interval(c.iqm_y), _interval(c.improvement),
            _p(c.permutation_p), _p(c.welch_p), f"**{c.verdict}**", row.notes]


CLAIM_HEADER = ["claim", "the paper's words", "measure", "mean, subject [95% CI]",
                "mean, baseline [95% CI]", "IQM, subject [95% CI]", "IQM, baseline [95% CI]",
                "P(subject > baseline) [95% CI]", "permutation p", "Welch p", "verdict", "notes"]


def _summary_line(row: Row) -> str:
    if row.comparison is None:
        return f"- Claim {row.claim} ({row.measure}): **{row.verdict}** — {row.subject}."
    c = row.comparison
    direction = "more than" if c.direction > 0 else "less than"
    return (f"- Claim {row.claim}: the paper says {row.subject} scores {direction} {row.baseline}"
            f" on “{row.measure}”: **{c.verdict}** (means {_fmt(c.mean_x.estimate)} vs "
            f"{_fmt(c.mean_y.estimate)}, permutation p = {_p(c.permutation_p)}).")


def selector_table(experiments: dict[str, dict[str, RunResult]]) -> list[str]:
    lines = []
    for exp_name, runs in experiments.items():
        for run, r in runs.items():
            if r.config.algo != "npv":
                continue
            episode_mean = r.episodes.groupby("seed")["short_frac"].mean().mean()
            lines.append([f"{exp_name}/{run}", r.config.env, r.config.rule, r.config.ambiguity,
                          f"{r.config.gamma_short:g}", _fmt(r.summary["short_frac"]),
                          _fmt(r.summary["short_differ_frac"]), _fmt(episode_mean)])
    return _table(["run", "bed", "rule", "ambiguity", "γ'", "share of steps Q' acted",
                   "share of steps Q' acted and differed from argmax Q",
                   "mean over seeds of the episodes' share"], lines)


def settings_section(experiments: dict[str, dict[str, RunResult]]) -> list[str]:
    """Fields equal in every run once, then each run's own values of the others."""
    configs = {f"{e}/{r}": res.config.to_dict() for e, runs in experiments.items()
               for r, res in runs.items()}
    fields = [f.name for f in dataclasses.fields(Config)]
    shared = [f for f in fields if len({json.dumps(c[f]) for c in configs.values()}) == 1]
    varying = [f for f in fields if f not in shared]
    first = next(iter(configs.values()))
    lines = ["Settings shared by every run:", ""]
    lines += _table(["field", "value"], [[f, f"`{first[f]}`"] for f in shared])
    lines += ["", "Settings that differ between runs:", ""]
    lines += _table(["run", *varying], [[name, *(f"`{c[f]}`" for f in varying)]
                                        for name, c in configs.items()])
    seeds = {name: res.config.seed_list for runs in experiments.values()
             for name, res in runs.items()}
    lines += ["", f"Seeds: {sorted({tuple(s) for s in seeds.values()})}."]
    return lines


def is_quick_run(experiments: dict[str, dict[str, RunResult]], manifest: dict | None) -> bool:
    if manifest is not None:
        return bool(manifest["quick"])
    return any(res.config == quick(EXPERIMENTS[e].runs[r])
               for e, runs in experiments.items() for r, res in runs.items())


def provenance_section(out: Path, manifest: dict | None,
                       experiments: dict[str, dict[str, RunResult]]) -> list[str]:
    first = next(iter(next(iter(experiments.values())).values()))
    source = manifest if manifest is not None else first.meta
    lines = ["## Provenance", "",
             f"- git commit: `{source.get('git_commit')}`; python {source.get('python')}; "
             f"{source.get('platform')}",
             f"- versions: {', '.join(f'{k} {v}' for k, v in source.get('versions', {}).items())}"]
    if manifest is not None:
        seconds = [v["train_seconds"] for runs in manifest["experiments"].values()
                   for v in runs.values()]
        last = manifest.get("last_call", {})
        lines += [f"- training wall time, summed over runs and reproduce calls: "
                  f"{sum(seconds):.1f} s ({len(seconds)} runs trained)",
                  f"- last `reproduce` call (train or skip, then plot): "
                  f"{last.get('wall_seconds', float('nan')):.1f} s, experiments "
                  f"{', '.join(last.get('experiments', []))}"]
    for runs in experiments.values():
        for name, r in runs.items():
            s = r.summary
            lines.append(f"- {r.config.env}/{name}: compile {_fmt(s['compile_seconds'])} s, "
                         f"run {_fmt(s['run_seconds'])} s, created {r.meta.get('created')}")
    return lines


def reference_section(experiments: dict[str, dict[str, RunResult]]) -> list[str]:
    """The gridworld's reference returns, all computed by dynamic programming, none learnt."""
    grid = [r.config for runs in experiments.values() for r in runs.values()
            if r.config.env == "gridworld"]
    if not grid:
        return []
    params = grid_params(grid[0])
    best, rand = optimal_return(params), random_policy_return(params)
    discounts = sorted({c.gamma for c in grid} | {c.gamma_short for c in grid if c.algo == "npv"})
    lines = ["### Gridworld reference returns (dynamic programming, not learnt)", "",
             "| policy | undiscounted return |", "|---|---|",
             f"| optimal (the patrol, every goal by a shortest path) | {_fmt(best)} |",
             f"| uniform random (exact expectation) | {_fmt(rand)} |"]
    lines += [f"| optimal for the discounted objective with γ = {g:g} (what a perfect "
              f"γ-learner converges to) | {_fmt(discounted_optimal_return(g, params))} |"
              for g in discounts]
    lines += ["", "Where the γ-optimal return is below the optimum, a learner that maximises "
              "the γ-discounted return — as DQN does — is *right* not to patrol: hovering beside "
              "a goal (−1 per step) is worth more under that discount than walking on to the "
              "next corner. The \"final state\" thresholds above are measured against the "
              "undiscounted optimum, as the paper's claim is."]
    return lines


def build_report(out: Path) -> str:
    """The whole report.md text, from the files under `out`."""
    out = Path(out)
    experiments = read_experiments(out)
    manifest = read_manifest(out)
    configs = [r.config for runs in experiments.values() for r in runs.values()]
    lines = []
    if is_quick_run(experiments, manifest):
        seeds = max(c.seeds for c in configs)
        steps = max(c.steps for c in configs)
        lines += [f"QUICK RUN — {seeds} seeds, {steps} steps: the verdicts below mean nothing", ""]
    lines += ["# NPV-DQN: the paper's claims against the data", "",
              "Each seed is one sample. Intervals: 95% bootstrap over seeds (BCa; percentile "
              "where BCa is undefined). IQM: interquartile mean. P(subject > baseline) + ½ P(=):"
              " Mann–Whitney U / (n·m). Tests: two-sided permutation test of the difference of "
              "means and Welch's t-test. Verdict at α = "
              f"{ALPHA:g} from the permutation test: *supported* if significant in the claimed "
              "direction, *contradicted* if significant against it, else *not supported*. "
              "Propositions: *supported* only if they hold at every logged point.", ""]
    rows, missing = claim_rows(experiments)
    lines += ["## Claims", ""] + _table(CLAIM_HEADER, [_row_cells(r) for r in rows])
    if missing:
        lines += ["", "Not evaluated: " + "; ".join(missing) + "."]
    lines += [""] + reference_section(experiments)
    lines += ["", "Proposition 1 assumes rewards all >= 0 (CartPole's are +1); Proposition 2 "
              "all <= 0 (the gridworld's are minus a distance).", "",
              "## Selector diagnostic (no verdict)", ""] + selector_table(experiments)
    lines += ["", "## Summary", ""] + [_summary_line(r) for r in rows]
    figures = sorted((out / "figures").glob("*.png"))
    lines += ["", "## Figures", ""] + [f"- [{p.stem}](figures/{p.name})" for p in figures]
    lines += ["", "## Settings", ""] + settings_section(experiments)
    lines += [""] + provenance_section(out, manifest, experiments)
    return "\n".join(lines) + "\n"


def write_report(out: Path) -> Path:
    path = Path(out) / REPORT
    path.write_text(build_report(out))
    return path
