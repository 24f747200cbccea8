"""report.md: each of the paper's claims (docs/decisions.md lists them) against the data, with
intervals, tests and a verdict.

Every number in the report is computed here from the run folders and reproduce.json; the only
numbers in the text are the paper's own words and the claims' definitions (episodes 15, 60 and
1–15, 15–50, the 90/95/99% levels, the 5-episode window). One seed is one sample.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from npvdqn.analysis import measures
from npvdqn.analysis.markdown import write_report_file
from npvdqn.analysis.stats import (
    ALPHA,
    PROPOSITION_COUNTEREXAMPLE,
    Comparison,
    Interval,
    compare,
    compare_crossings,
    covariance,
    covariance_bound,
    holm,
    ratio_of_means_ci,
    td_target_variance,
    verdict,
)
from npvdqn.config import Config, used_fields
from npvdqn.envs import discounted_optimal_return, optimal_return, random_policy_return
from npvdqn.experiments.presets import EXPERIMENTS, quick, read_experiments, read_manifest
from npvdqn.io.tables import RunResult

THRESHOLD_FRACTIONS = (0.90, 0.95, 0.99)
PRIMARY_FRACTION = 0.95
ROLLING_WINDOW = 5
CLAIM3_EPISODE = 15
"""The episode at which the paper says γ' = 0.8 is a bit behind DQN."""
LAST_GRID_EPISODE = 50
"""The end of the paper's Fig. 6."""
CARTPOLE_EXPERIMENTS = {"cartpole": "", "cartpole-literal": "time limit as termination"}
"""The experiments that answer claim 1, and the tag of each one's row."""

PROPOSITION = {"cartpole": "Prop. 1: rewards all >= 0 (CartPole: +1 per step)",
               "gridworld": "Prop. 2: rewards all <= 0 (gridworld: −distance to the goal)"}
VARIANCE_OBJECTS = {"target_var_short_sameq": "the same target Q̂ (exact object)",
                    "target_var_short": "Q' with its own target Q̂' (NPV runs)"}
"""The train-log column of each variance under γ', and what it compares."""

Experiments = dict[str, dict[str, RunResult]]


@dataclass(frozen=True)
class ClaimRow:
    """One tested line of the claims table: a subject against a baseline on one measure."""

    family: str
    """The claim number: Holm's adjustment runs over the rows of one family."""
    tag: str
    """What tells this reading apart within its claim ("primary", a level, …), or ""."""
    words: str
    measure: str
    subject: str
    baseline: str
    comparison: Comparison
    notes: str = ""
    only_censoring: bool = False
    """No seed of either group reached the level: the values are episode counts alone."""
    holm_p: float = np.nan
    verdict: str = ""
    """From holm_p, set by `with_holm_verdicts`."""

    @property
    def label(self) -> str:
        return f"{self.family} ({self.tag})" if self.tag else self.family


@dataclass(frozen=True)
class PropositionRow:
    """One line of the propositions: how often Var under γ' <= Var under γ, and where not."""

    bed: str
    which: str
    """The object compared: the same target Q̂ under both discounts, or Q' with its own."""
    held: int
    total: int
    failures: pd.DataFrame
    """The violating points (measures.violations)."""

    @property
    def words(self) -> str:
        return (f"“the variance of the TD target is no larger under γ' < γ” — "
                f"{PROPOSITION[self.bed]}")

    @property
    def measure(self) -> str:
        return (f"{self.bed}: share of logged points (seed × bin, all {self.bed} runs) where "
                f"Var[r + γ'·max Q(s')] <= Var[r + γ·max Q(s')], with "
                f"{VARIANCE_OBJECTS[self.which]}")

    @property
    def verdict(self) -> str:
        return "supported" if self.held == self.total else "contradicted"

    @property
    def notes(self) -> str:
        if self.held == self.total:
            return "holds at every logged point"
        k = measures.updates_before_holding(self.failures)
        steps = sorted(self.failures["step"].unique())
        events = measures.distinct_events(self.failures)
        return (f"fails at {self.total - self.held} points, {events} distinct events (runs "
                f"that share a seed's initial networks repeat a point), "
                f"at step{'s' if len(steps) > 1 else ''} {', '.join(map(str, steps))} only; "
                f"holds at every logged point after the first {k} gradient "
                f"update{'' if k == 1 else 's'}")


def _fmt(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.4g}"


def _interval(i: Interval | None) -> str:
    return "—" if i is None else f"{_fmt(i.estimate)} [{_fmt(i.low)}, {_fmt(i.high)}]"


def _p(p: float) -> str:
    return "n/a" if not np.isfinite(p) else f"{p:.3g}"


def common_last_episode(runs: Iterable[RunResult], cap: int | None = None) -> int:
    """The fewest episodes any seed of these runs finished, at most `cap`."""
    fewest = min(measures.fewest_episodes(r.episodes) for r in runs)
    return fewest if cap is None else min(cap, fewest)


def identical_note(a: str, b: str) -> str:
    return f"{a} and {b} are identical episode for episode (every return, length and step)"


# ---- claim 1: CartPole ---------------------------------------------------------------------------

def cartpole_rows(experiment: str, runs: dict[str, RunResult]) -> list[ClaimRow]:
    npv, dqn = (measures.mean_after(runs[r].episodes, 60) for r in ("npv", "dqn"))
    notes = f"ratio NPV/DQN of the means: {_interval(ratio_of_means_ci(npv, dqn))} (paper: 1.6)"
    if measures.identical_episodes(runs["npv"].episodes, runs["dqn"].episodes):
        notes += (f"; {identical_note(f'{experiment}/npv', f'{experiment}/dqn')}, so this "
                  "row compares a run with itself")
    return [ClaimRow(
        "1", CARTPOLE_EXPERIMENTS[experiment],
        "“the sum of the rewards is getting gradually higher after the 60th episode, leading "
        "to a 60% increase over the original DQN” (Fig. 4)",
        f"{experiment}: per seed: mean training return over its episodes 61..end",
        "NPV-DQN γ'=0.7", "DQN", compare(npv, dqn, direction=1), notes)]


# ---- claim 2: episodes to the final state --------------------------------------------------------

FINAL_STATE_WORDS = ("“reaches the final state after 35 episodes instead of 45” (Figs. 5–6; "
                     "claimed: NPV fewer)")
TARGET_WORDS = {"plateau": "the γ-optimal return", "optimum": "the undiscounted optimum"}


ONLY_CENSORING_NOTE = "; neither reached it, so the test compares episode counts"


def _final_state_row(tag: str, measure: str, name: str, runs: dict[str, RunResult],
                     comparison: Comparison, notes: str, only_censoring: bool) -> ClaimRow:
    return ClaimRow("2", tag, FINAL_STATE_WORDS, measure,
                    f"NPV-DQN γ'={measures.short_discounts(runs[name].config)}", "DQN", comparison,
                    notes + (ONLY_CENSORING_NOTE if only_censoring else ""), only_censoring)


def _stays_row(runs: dict[str, RunResult], name: str, line: measures.FinalStateLine,
               tag: str, window: int = 1) -> ClaimRow:
    """Per seed: the first episode from which every later return (or `window`-episode mean)
    stays at or above the line."""
    npv, npv_cens = measures.episodes_to_level(runs[name].episodes, line.level, window=window)
    dqn, dqn_cens = measures.episodes_to_level(runs["dqn"].episodes, line.level, window=window)
    what = "training return" if window == 1 else f"mean of {window} consecutive training returns"
    measure = (f"per seed: first episode from which every later {what} is >= "
               f"{line.fraction:.0%} of the way from random to {TARGET_WORDS[line.target]} "
               f"({_fmt(line.level)})")
    notes = (f"censored (never stays there; counted as episodes + 1): NPV {npv_cens}/"
             f"{len(npv)}, DQN {dqn_cens}/{len(dqn)}")
    return _final_state_row(tag, measure, name, runs, compare(npv, dqn, direction=-1), notes,
                            (npv_cens, dqn_cens) == (len(npv), len(dqn)))


def _crossing_row(runs: dict[str, RunResult], name: str,
                  line: measures.FinalStateLine) -> ClaimRow:
    """Where the seed-averaged curves first reach the line, as one reads a figure."""
    last = common_last_episode([runs[name], runs["dqn"]])
    npv = measures.return_curves(runs[name].episodes, last)
    dqn = measures.return_curves(runs["dqn"].episodes, last)
    measure = (f"first episode at which the seed-mean training return reaches {line.fraction:.0%}"
               f" of the way from random to {TARGET_WORDS[line.target]} ({_fmt(line.level)}); "
               f"episodes 1–{last}, every seed in each point; never: {last + 1}")
    comparison = compare_crossings(npv, dqn, line.level, direction=-1)
    never = (comparison.mean_x.estimate, comparison.mean_y.estimate) == (last + 1, last + 1)
    return _final_state_row(f"{line.fraction:.0%} {line.target}, seed-mean curve", measure, name,
                            runs, comparison, "", never)


def final_state_rows(runs: dict[str, RunResult]) -> list[ClaimRow]:
    config = runs["dqn"].config
    rows = []
    for name in ("npv-0.7", "npv-0.8"):
        primary = measures.final_state_line(config, "plateau", PRIMARY_FRACTION)
        rows.append(_stays_row(runs, name, primary, "primary"))
        rows += [_stays_row(runs, name, measures.final_state_line(config, "plateau", f),
                            f"{f:.0%} plateau")
                 for f in THRESHOLD_FRACTIONS if f != PRIMARY_FRACTION]
        rows.append(_stays_row(runs, name, primary,
                               f"{PRIMARY_FRACTION:.0%} plateau, {ROLLING_WINDOW}-episode mean",
                               window=ROLLING_WINDOW))
        rows.append(_crossing_row(runs, name, primary))
        rows += [_stays_row(runs, name, measures.final_state_line(config, "optimum", f),
                            f"{f:.0%} optimum, the paper's literal line")
                 for f in THRESHOLD_FRACTIONS]
    return rows


# ---- claims 3 and 4: the gridworld curves --------------------------------------------------------

def gridworld_curve_rows(runs: dict[str, RunResult]) -> list[ClaimRow]:
    dqn, npv7, npv8 = (runs[r].episodes for r in ("dqn", "npv-0.7", "npv-0.8"))
    last = common_last_episode(runs.values(), LAST_GRID_EPISODE)
    at = CLAIM3_EPISODE
    behind = "“γ' = 0.8 is a bit behind DQN at episode 15 and better before and after” (Fig. 5–6)"
    fast = "“NPV-DQN learns faster” (Figs. 5–6)"

    def window(episodes: pd.DataFrame, first: int, end: int) -> np.ndarray:
        return measures.mean_window(episodes, first, end)

    return [
        ClaimRow("3", f"at {at}, claimed: behind", behind,
                 f"per seed: training return of episode {at}", "NPV-DQN γ'=0.8", "DQN",
                 compare(measures.return_at(npv8, at), measures.return_at(dqn, at),
                         direction=-1)),
        ClaimRow("3", "before", behind,
                 f"per seed: mean training return over episodes 1–{at - 1}", "NPV-DQN γ'=0.8",
                 "DQN", compare(window(npv8, 1, at - 1), window(dqn, 1, at - 1), direction=1)),
        ClaimRow("3", "after", behind,
                 f"per seed: mean training return over episodes {at + 1}–{last}",
                 "NPV-DQN γ'=0.8", "DQN",
                 compare(window(npv8, at + 1, last), window(dqn, at + 1, last), direction=1)),
        ClaimRow("4", "", fast, "per seed: mean training return over episodes 1–15",
                 "NPV-DQN γ'=0.7", "DQN",
                 compare(window(npv7, 1, 15), window(dqn, 1, 15), direction=1)),
        ClaimRow("4", "", fast, f"per seed: mean training return over episodes 15–{last}",
                 "NPV-DQN γ'=0.7", "DQN",
                 compare(window(npv7, 15, last), window(dqn, 15, last), direction=1)),
    ]


def with_holm_verdicts(rows: list[ClaimRow]) -> list[ClaimRow]:
    """Holm's adjustment over the rows of each claim, and each row's verdict from it."""
    adjusted = {}
    for family in dict.fromkeys(r.family for r in rows):
        members = [i for i, r in enumerate(rows) if r.family == family]
        for i, p in zip(members, holm([rows[i].comparison.permutation_p for i in members]),
                        strict=True):
            adjusted[i] = float(p)
    return [dataclasses.replace(
        r, holm_p=adjusted[i], verdict=verdict(r.comparison.direction, r.comparison.difference,
                                               adjusted[i], only_censoring=r.only_censoring))
        for i, r in enumerate(rows)]


def claim_rows(experiments: Experiments) -> tuple[list[ClaimRow], list[str]]:
    """The rows that the runs present allow (verdicts set), and a note for each claim they do
    not."""
    rows, missing = [], []
    for name in CARTPOLE_EXPERIMENTS:
        if {"dqn", "npv"} <= set(experiments.get(name, {})):
            rows += cartpole_rows(name, experiments[name])
        else:
            missing.append(f"claim 1 on experiment `{name}` (not run)")
    grid = experiments.get("gridworld", {})
    if {"dqn", "npv-0.7", "npv-0.8"} <= set(grid):
        rows += final_state_rows(grid) + gridworld_curve_rows(grid)
    else:
        missing.append("claims 2–4 (experiment `gridworld` not run)")
    return with_holm_verdicts(rows), missing


# ---- claim 5: the propositions -------------------------------------------------------------------

def bed_logs(experiments: Experiments, bed: str) -> dict[str, pd.DataFrame]:
    return {f"{e}/{r}": res.train_log for e, runs in experiments.items()
            for r, res in runs.items() if res.config.env == bed}


def logged_points(logs: dict[str, pd.DataFrame], column: str) -> int:
    return sum(len(log[[column, "target_var_long"]].dropna()) for log in logs.values()
               if column in log)


def proposition_rows(experiments: Experiments) -> list[PropositionRow]:
    rows = []
    for bed in PROPOSITION:
        logs = bed_logs(experiments, bed)
        for column in VARIANCE_OBJECTS:
            total = logged_points(logs, column)
            if total:
                failures = measures.violations(logs, column)
                rows.append(PropositionRow(bed, column, total - len(failures), total, failures))
    return rows


def violations_table(rows: list[PropositionRow]) -> list[str]:
    """Each distinct violating point once, with the runs that log it."""
    lines = []
    for row in rows:
        events = row.failures.groupby(["seed", "step", "updates", "var_short", "var_long",
                                       "excess"], sort=True)["run"].agg(", ".join)
        lines += [[row.bed, VARIANCE_OBJECTS[row.which], str(seed), str(step), str(updates),
                   _fmt(short), _fmt(long_), f"{excess:+.1%}", runs]
                  for (seed, step, updates, short, long_, excess), runs in events.items()]
    return _table(["bed", "object", "seed", "step", "updates so far", "Var γ'", "Var γ",
                   "(Var γ' − Var γ) / Var γ", "runs"], lines)


def counterexample_line(gamma: float, gamma_short: float) -> str:
    r, z = PROPOSITION_COUNTEREXAMPLE
    long_, short = (td_target_variance(r, z, gamma=g) for g in (gamma, gamma_short))
    bound = covariance_bound(z, gamma=gamma, gamma_short=gamma_short)
    return (f"A minimal counterexample (worked by hand in tests/test_stats.py): two transitions "
            f"with r = {r} and Z = max Q̂(s') = {z}, all >= 0 as Proposition 1 asks (negate both "
            f"for Proposition 2). With γ = {gamma:g}, γ′ = {gamma_short:g}: Cov(r, Z) = "
            f"{_fmt(covariance(r, z))} < −(γ + γ′)/2 · Var Z = {_fmt(bound)}, and indeed "
            f"Var[r + γ′Z] = {_fmt(short)} > Var[r + γZ] = {_fmt(long_)}. The proof's step (3), "
            "var[Y + βZ] <= var[Y + Z] for Y, Z >= 0 and 0 <= β <= 1, is what fails: it needs "
            "the covariance condition, not signs.")


def proposition_section(rows: list[PropositionRow], experiments: Experiments) -> list[str]:
    configs = [r.config for runs in experiments.values() for r in runs.values()]
    gamma = configs[0].gamma
    gamma_short = min(min(c.gamma_short) for c in configs if c.algo == "npv")
    lines = ["### Propositions: where they fail, and when they hold", "",
             "Every logged point where the variance under γ' exceeds the one under γ, each "
             "distinct point once (a logged point is the mean over a bin of the minibatch "
             "variances; `updates so far` counts the seed's gradient steps up to its end):", ""]
    lines += violations_table(rows)
    lines += ["", "For one minibatch with Z = max_a' Q̂(s', a') and the same Q̂ under both "
              "discounts, Var[r + γZ] − Var[r + γ′Z] = (γ − γ′)·((γ + γ′)·Var Z + 2·Cov(r, Z)): "
              "the variance grows with the discount exactly when Cov(r, Z) >= −(γ + γ′)/2 · "
              "Var Z. The signs of the rewards (the propositions' hypotheses) do not decide it; "
              "a reward that falls where the next value rises, enough, breaks it. In these runs "
              "that happened only in the first logged bins (see `updates so far`), while the "
              "networks were (nearly) untrained. With Q' and its own Q̂' the Z "
              "differ between the two targets, and the propositions do not speak to that "
              "comparison at all.", "", counterexample_line(gamma, gamma_short)]
    return lines


# ---- rendering -----------------------------------------------------------------------------------

def _table(header: list[str], lines: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return out + ["| " + " | ".join(cell.replace("|", "\\|") for cell in line) + " |"
                  for line in lines]


CLAIM_HEADER = ["claim", "the paper's words", "measure", "subject [95% CI]",
                "baseline [95% CI]", "IQM, subject [95% CI]", "IQM, baseline [95% CI]",
                "P(subject > baseline) [95% CI]", "permutation p", "Holm p", "Welch p",
                "verdict", "notes"]


def _claim_cells(row: ClaimRow) -> list[str]:
    c = row.comparison
    return [row.label, row.words, row.measure,
            f"{row.subject}: {_interval(c.mean_x)}", f"{row.baseline}: {_interval(c.mean_y)}",
            _interval(c.iqm_x), _interval(c.iqm_y), _interval(c.improvement),
            _p(c.permutation_p), _p(row.holm_p), _p(c.welch_p), f"**{row.verdict}**",
            row.notes]


def _proposition_cells(row: PropositionRow) -> list[str]:
    share = f"{row.held}/{row.total} points ({row.held / row.total:.1%})"
    return ["5", row.words, row.measure, share, *["—"] * 8, row.verdict, row.notes]


def _claim_summary(row: ClaimRow) -> str:
    c = row.comparison
    direction = "more than" if c.direction > 0 else "less than"
    return (f"- Claim {row.label}: the paper says {row.subject} scores {direction} "
            f"{row.baseline} on “{row.measure}”: **{row.verdict}** ({_fmt(c.mean_x.estimate)} "
            f"vs {_fmt(c.mean_y.estimate)}, permutation p = {_p(c.permutation_p)}, Holm p = "
            f"{_p(row.holm_p)}).")


def _proposition_summary(row: PropositionRow) -> str:
    return (f"- Claim 5 ({row.measure}): **{row.verdict}** — {row.held}/{row.total} points; "
            f"{row.notes}.")


def rules_paragraph(rows: list[ClaimRow], gamma: float) -> list[str]:
    families = {f: sum(r.family == f for r in rows) for f in dict.fromkeys(r.family for r in rows)}
    sizes = ", ".join(f"claim {f}: {n}" for f, n in families.items())
    return [
        "How to read it. Each seed is one sample. Intervals: 95% bootstrap over seeds (BCa; "
        "percentile where BCa is undefined, and for crossings). *Subject* and *baseline*: the "
        "mean over seeds of the row's per-seed measure, or, for a seed-mean-curve row, the "
        "episode at which the curve averaged over seeds first reaches the level. IQM: "
        "interquartile mean. P(subject > baseline) + ½ P(=): Mann–Whitney U / (n·m). A seed "
        "that never stays at a level counts as its number of episodes + 1 (censored).",
        "",
        "The verdict rules, in full:",
        "",
        "1. The test of a row is the two-sided permutation test of the difference (of the means "
        "over seeds; of the crossing episodes for a seed-mean-curve row). Welch's t-test is "
        "shown beside it and decides nothing.",
        f"2. Multiple comparisons: Holm's step-down adjustment over all rows of the same claim "
        f"({sizes} rows), every reading and every subject of the claim in one family. The "
        "verdict uses the Holm-adjusted p.",
        f"3. *Supported*: Holm p < α = {ALPHA:g} and the difference in the claimed direction. "
        f"*Contradicted*: Holm p < {ALPHA:g} and the difference against the claimed direction. "
        "Otherwise *not supported*.",
        "4. The one exception: where no seed of either group ever stays at the level (or "
        "neither seed-mean curve reaches it), every value is a censoring value (an episode "
        "count), so the test compares how many episodes the runs had and says nothing of the "
        "claim: *not supported*, whatever the p.",
        "5. Propositions 1–2 are statements about every minibatch: *supported* only if they "
        "hold at every logged point, else *contradicted* — with where they fail, below.",
        "",
        "A reading chosen after seeing data: the primary reading of claim 2, the plateau a "
        f"γ = {gamma:g} learner can reach (95% of the way from the random policy's return to "
        "the γ-optimal one), was chosen after the first full run of this reproduction, which "
        "had shown that no seed of any algorithm ever stays at a level measured against the "
        "undiscounted optimum (those rows below: every seed censored). The first edition's "
        "primary reading (95% of the way to the undiscounted optimum) is kept below as the "
        "paper's literal line, and Holm's adjustment runs over every reading of the claim, the "
        "primary one included.",
    ]


def identical_section(experiments: Experiments) -> list[str]:
    """Runs of one experiment whose episodes are identical, and how often Q' acted in them."""
    lines = []
    for name, runs in experiments.items():
        pairs = measures.identical_pairs({r: res.episodes for r, res in runs.items()})
        for a, b in pairs:
            never = [f"{name}/{r}" for r in (a, b) if runs[r].config.algo == "npv"
                     and runs[r].summary["short_frac"] == 0]
            why = (f" Q' never acted in {', '.join(never)}: with two actions eq. 11's ratio is 0 "
                   "for both networks whenever the values differ (docs/decisions.md), so the "
                   "selector cannot fire." if never else "")
            lines.append(f"- {identical_note(f'{name}/{a}', f'{name}/{b}')}: their curves lie on "
                         f"top of each other in every figure (the second one drawn dashed).{why}")
    return ["## Identical runs", ""] + lines + [""] if lines else []


def selector_table(experiments: Experiments) -> list[str]:
    lines = []
    for exp_name, runs in experiments.items():
        for run, r in runs.items():
            if r.config.algo != "npv":
                continue
            episode_mean = r.episodes.groupby("seed")["short_frac"].mean().mean()
            lines.append([f"{exp_name}/{run}", r.config.env, r.config.rule, r.config.ambiguity,
                          measures.short_discounts(r.config), _fmt(r.summary["short_frac"]),
                          _fmt(r.summary["short_differ_frac"]), _fmt(episode_mean)])
    return _table(["run", "bed", "rule", "ambiguity", "γ'", "share of steps Q' acted",
                   "share of steps Q' acted and differed from argmax Q",
                   "mean over seeds of the episodes' share"], lines)


def _setting(value) -> str:
    """A config value as the command line takes it: a sequence as its items, `0.9, 0.7`."""
    if isinstance(value, list | tuple):
        return f"`{', '.join(str(v) for v in value)}`"
    return f"`{value}`"


def paper_settings_section(experiments: Experiments) -> list[str]:
    """Fields equal in every run once, then each run's own values of the others."""
    configs = {f"{e}/{r}": res.config.to_dict() for e, runs in experiments.items()
               for r, res in runs.items()}
    used = {f for runs in experiments.values() for res in runs.values()
            for f in used_fields(res.config)}
    fields = [f.name for f in dataclasses.fields(Config) if f.name in used]
    shared = [f for f in fields if len({json.dumps(c[f]) for c in configs.values()}) == 1]
    varying = [f for f in fields if f not in shared]
    first = next(iter(configs.values()))
    lines = ["Settings shared by every run:", ""]
    lines += _table(["field", "value"], [[f, _setting(first[f])] for f in shared])
    lines += ["", "Settings that differ between runs:", ""]
    lines += _table(["run", *varying], [[name, *(_setting(c[f]) for f in varying)]
                                        for name, c in configs.items()])
    seeds = {name: res.config.seed_list for runs in experiments.values()
             for name, res in runs.items()}
    lines += ["", f"Seeds: {sorted({tuple(s) for s in seeds.values()})}."]
    return lines


def is_quick_run(experiments: Experiments, manifest: dict | None) -> bool:
    if manifest is not None:
        return bool(manifest["quick"])
    return any(res.config == quick(EXPERIMENTS[e].runs[r])
               for e, runs in experiments.items() for r, res in runs.items())


def paper_provenance_section(out: Path, manifest: dict | None, experiments: Experiments
                             ) -> list[str]:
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
    for experiment, runs in experiments.items():
        for name, r in runs.items():
            s = r.summary
            lines.append(f"- {experiment}/{name}: compile {_fmt(s['compile_seconds'])} s, "
                         f"run {_fmt(s['run_seconds'])} s, created {r.meta.get('created')}")
    return lines


def reference_section(experiments: Experiments) -> list[str]:
    """The gridworld's reference returns, all computed by dynamic programming, none learnt."""
    grid = [r.config for runs in experiments.values() for r in runs.values()
            if r.config.env == "gridworld"]
    if not grid:
        return []
    params = grid[0].grid_params
    best, rand = optimal_return(params), random_policy_return(params)
    discounts = sorted({c.gamma for c in grid}
                       | {g for c in grid if c.algo == "npv" for g in c.gamma_short})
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
              "next corner. So claim 2's primary reading waits for the plateau such a learner "
              "can reach (the γ-optimal return of the runs' γ); the lines measured against the "
              "undiscounted optimum are the paper's literal reading."]
    return lines


def build_paper_report(out: Path) -> str:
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
    rows, missing = claim_rows(experiments)
    propositions = proposition_rows(experiments)
    lines += ["# NPV-DQN: the paper's claims against the data", ""] + rules_paragraph(
        rows, configs[0].gamma)
    lines += ["", "## Claims", ""] + _table(
        CLAIM_HEADER, [_claim_cells(r) for r in rows] + [_proposition_cells(r)
                                                         for r in propositions])
    if missing:
        lines += ["", "Not evaluated: " + "; ".join(missing) + "."]
    lines += [""] + reference_section(experiments)
    lines += ["", "Proposition 1 assumes rewards all >= 0 (CartPole's are +1); Proposition 2 "
              "all <= 0 (the gridworld's are minus a distance).", ""]
    if propositions:
        lines += proposition_section(propositions, experiments) + [""]
    lines += identical_section(experiments)
    lines += ["## Selector diagnostic (no verdict)", ""] + selector_table(experiments)
    lines += ["", "## Summary", ""] + [_claim_summary(r) for r in rows]
    lines += [_proposition_summary(r) for r in propositions]
    figures = sorted((out / "figures").glob("*.png"))
    lines += ["", "## Figures", ""] + [f"- [{p.stem}](figures/{p.name})" for p in figures]
    lines += ["", "## Settings", ""] + paper_settings_section(experiments)
    lines += [""] + paper_provenance_section(out, manifest, experiments)
    return "\n".join(lines) + "\n"


def write_paper_report(out: Path) -> Path:
    """report.md of the reproduction in `out`, from its files alone."""
    return write_report_file(out, build_paper_report(out))
