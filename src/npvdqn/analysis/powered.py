"""The second study's scores, tests and report (results/study2/PLAN.md), from its folder alone.

Per seed, two normalised metrics of the greedy evaluations: `final` (the last evaluation's
mean episode score) and `auc` (the mean over the evaluations). An episode's score is its return,
or its speed where the environment says so (`SuiteEnv.episode_scores`). The hypotheses pair
agents by seed; each gets a sign-flip difference test and an equivalence test (TOST) with the
plan's margin, Holm-corrected within each family (`npvdqn.analysis.stats`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from npvdqn.analysis import scores, stats
from npvdqn.analysis.markdown import interval, number, p_value, table, write_report_file
from npvdqn.analysis.plots import FIGURES_DIR, curve_panels, figures_folder, save_figure
from npvdqn.analysis.scores import METRICS
from npvdqn.io.folders import is_complete, read_run
from npvdqn.io.tables import RunResult
from npvdqn.jobs.presets import MAX_REWARDS, POWERED_AGENTS, STUDY_MANIFEST, SUITES, SuiteEnv

MARGIN = 0.05
"""The plan's equivalence margin δ (normalised)."""


def seed_scores(run: RunResult, env: SuiteEnv, normalisation: dict) -> dict[str, np.ndarray]:
    """{"final": [S], "auc": [S]}: the normalised metrics of each seed, in seed order (an
    episode's score is its return or its speed, `SuiteEnv.episode_scores`)."""
    _, curves = scores.greedy_curves(run, env.episode_scores)
    normalised = scores.normalise(curves, normalisation[env.name])
    return {"final": normalised[:, -1], "auc": normalised.mean(axis=1)}


@dataclass(frozen=True)
class Hypothesis:
    key: str
    claim: str
    x: str
    y: str
    caveat: str = ""
    """What a reader must know beside the verdict (not part of the registered plan)."""


PERTURB_CAVEAT = ("agents keep their acting rule in evaluation, so `perturb`'s final score is "
                  "that of an agent still deviating at random at its rate")


HYPOTHESES = (
    Hypothesis("H1", "NPV-DQN differs from DQN", "npv", "dqn"),
    Hypothesis("H2", "the selector's information matters: NPV differs from random deviation "
               "at its rate", "npv", "perturb", PERTURB_CAVEAT),
    Hypothesis("H3", "the ambiguity signal matters: NPV differs from a fixed-rate short head",
               "npv", "mix"),
    Hypothesis("H4", "the auxiliary task matters: a short head that only learns changes DQN",
               "largest", "dqn"),
    Hypothesis("H5", "plain perturbation matters: random deviation changes the agent with the "
               "auxiliary head", "perturb", "largest", PERTURB_CAVEAT),
)
"""results/study2/PLAN.md's hypotheses, each tested on both metrics."""

SENSITIVITY = tuple(Hypothesis(f"{x} − {y}", f"{x} against {y}", x, y)
                    for x in ("npv-0.5", "npv-0.9") for y in ("npv", "dqn"))
"""The plan's exploratory γ' sensitivity: each other γ' against NPV-DQN (γ' 0.7) and DQN."""


@dataclass(frozen=True)
class StudyData:
    out: Path
    manifest: dict
    normalisation: dict
    tuning: dict
    pilot: dict
    power: dict
    envs: list[SuiteEnv]
    runs: dict[tuple[str, str], RunResult]

    @property
    def confirmatory(self) -> list[SuiteEnv]:
        return [e for e in self.envs if self.tuning[e.name]["admitted"]]

    def scores(self, env: SuiteEnv, agent: str, metric: str) -> np.ndarray:
        return seed_scores(self.runs[(env.name, agent)], env, self.normalisation)[metric]

    def complete(self, envs: list[SuiteEnv], *agents: str) -> bool:
        return all((e.name, a) in self.runs for e in envs for a in agents)


def _json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def load(out: Path) -> StudyData:
    out = Path(out)
    manifest = _json(out / STUDY_MANIFEST)
    runs = {}
    for cell in manifest.get("cells", {}).values():
        if is_complete(out / cell["path"]):
            runs[(cell["env"], cell["agent"])] = read_run(out / cell["path"])
    tuning = _json(out / "tuning.json")
    envs = [e for e in SUITES["powered"] if e.name in tuning]
    return StudyData(out, manifest, _json(out / "normalisation.json"), tuning,
                     _json(out / "pilot.json"), _json(out / "power.json"), envs, runs)


# ---- the tests ----

@dataclass(frozen=True)
class TestRow:
    hypothesis: Hypothesis
    metric: str
    difference: stats.Interval  # D with its 95% interval
    interval90: stats.Interval  # D with its 90% interval (beside the TOST)
    p: float
    p_tost: float
    p_holm: float = float("nan")
    p_tost_holm: float = float("nan")

    @property
    def verdict(self) -> str:
        differs, equivalent = self.p_holm < stats.ALPHA, self.p_tost_holm < stats.ALPHA
        if differs and equivalent:
            return f"differs ({'+' if self.difference.estimate > 0 else '−'}), by less than δ"
        if differs:
            return "differs: " + ("higher" if self.difference.estimate > 0 else "lower")
        return "equivalent (|D| < δ)" if equivalent else "inconclusive"


def differences(data: StudyData, h: Hypothesis, metric: str,
                envs: list[SuiteEnv]) -> tuple[np.ndarray, ...]:
    return stats.paired_differences([data.scores(e, h.x, metric) for e in envs],
                                    [data.scores(e, h.y, metric) for e in envs])


def tests(data: StudyData) -> list[TestRow]:
    """The two pre-registered families (difference, equivalence), each Holm-adjusted."""
    envs = data.confirmatory
    rows = []
    for h in HYPOTHESES:
        if not envs or not data.complete(envs, h.x, h.y):
            continue
        for metric in METRICS:
            d = differences(data, h, metric, envs)
            rows.append(TestRow(h, metric, stats.task_means_ci(d),
                                stats.task_means_ci(d, confidence=0.90),
                                stats.sign_flip_p(d), stats.tost_p(d, MARGIN)))
    if not rows:
        return rows
    holm = stats.holm([r.p for r in rows])
    holm_tost = stats.holm([r.p_tost for r in rows])
    return [TestRow(r.hypothesis, r.metric, r.difference, r.interval90, r.p, r.p_tost,
                    float(a), float(b)) for r, a, b in zip(rows, holm, holm_tost, strict=True)]


def secondary(data: StudyData) -> list[tuple[Hypothesis, str, float, float, float]]:
    """Per confirmatory environment, each hypothesis's auc difference: (hypothesis, env, mean
    difference, p, Holm-adjusted p over the whole family)."""
    rows = []
    for h in HYPOTHESES:
        for env in data.confirmatory:
            if data.complete([env], h.x, h.y):
                (d,) = differences(data, h, "auc", [env])
                rows.append((h, env.name, float(d.mean()), stats.sign_flip_p([d])))
    holm = stats.holm([r[3] for r in rows]) if rows else []
    return [(*r, float(a)) for r, a in zip(rows, holm, strict=True)]


# ---- the report ----

def label(agent: str) -> str:
    return POWERED_AGENTS[agent].label


def answer_section(data: StudyData, rows: list[TestRow]) -> list[str]:
    envs = data.confirmatory
    if not rows:
        return ["**The study is incomplete**: not every cell of the confirmatory environments "
                "exists yet, so no hypothesis is tested.", ""]
    lines = [f"**The answer.** {len(envs)} of {len(data.envs)} candidate environments admitted "
             f"(DQN learns there: {', '.join(e.name for e in envs)}), "
             f"{data.power.get('seeds')} seeds per cell; D is the mean over those environments "
             "of the per-environment mean difference of normalised scores (0 = random, 1 = "
             "the environment's reference score, named in its table below"
             f"{above_reference(data)}); δ = {MARGIN}."]
    for row in rows:
        if row.metric != "final":
            continue
        auc = next(r for r in rows if r.hypothesis is row.hypothesis and r.metric == "auc")
        lines.append(f"{row.hypothesis.key} ({row.hypothesis.x} − {row.hypothesis.y}): final "
                     f"D = {interval(row.difference, 3)}, {row.verdict}; "
                     f"auc D = {interval(auc.difference, 3)}, {auc.verdict}"
                     + (f" ({row.hypothesis.caveat})." if row.hypothesis.caveat else "."))
    mde = data.power.get("mde", {})
    lines.append(f"With these seeds the smallest difference the tests find with power 0.8 at "
                 f"Holm's first level is {number(mde.get('final'), 3)} (final) and "
                 f"{number(mde.get('auc'), 3)} (auc).")
    return [" ".join(lines), ""]


def above_reference(data: StudyData) -> str:
    """"; it is not a best where … exceeds 1: ENV (agent score, …)", or "" where none does."""
    found = []
    for env in data.envs:
        means = {a: float(np.mean(data.scores(env, a, "final"))) for a in POWERED_AGENTS
                 if (env.name, a) in data.runs}
        above = [f"{a} {v:.3f}" for a, v in means.items() if v > 1]
        if above:
            found.append(f"{env.name} ({', '.join(above)})")
    return ("; it is not a best where an agent's mean final exceeds 1: " + "; ".join(found)
            if found else "")


def tests_section(rows: list[TestRow]) -> list[str]:
    cells = [[r.hypothesis.key, r.hypothesis.claim, r.metric,
              f"{r.hypothesis.x} − {r.hypothesis.y}", interval(r.difference, 3), p_value(r.p),
              p_value(r.p_holm), interval(r.interval90, 3), p_value(r.p_tost),
              p_value(r.p_tost_holm), r.verdict + (" †" if r.hypothesis.caveat else "")]
             for r in rows]
    caveats = sorted({(r.hypothesis.key, r.hypothesis.caveat) for r in rows if r.hypothesis.caveat})
    return ["## The pre-registered hypotheses (results/study2/PLAN.md)", "",
            "D: mean over the confirmatory environments of the seed-paired mean difference, "
            "with its 95% paired stratified-bootstrap interval. p: two-sided sign-flip test "
            "(9,999 draws); TOST: two one-sided sign-flip tests against ±δ, beside D's 90% "
            "interval. Holm within each family of ten.", "",
            *table(["", "claim", "metric", "pair", "D [95% CI]", "p", "p (Holm)",
                     "D [90% CI]", "p TOST", "p TOST (Holm)", "verdict"], cells),
            *([f"† {' and '.join(k for k, _ in caveats)}: {caveats[0][1]} (the plan stands as "
               "registered).", ""] if caveats else [])]


def secondary_section(data: StudyData) -> list[str]:
    rows = [[h.key, env, number(d, 3), p_value(p), p_value(ph),
             "differs" if ph < stats.ALPHA else "—"] for h, env, d, p, ph in secondary(data)]
    if not rows:
        return []
    return ["## Secondary: per environment, auc (pre-registered)", "",
            "Mean paired difference x − y of the normalised auc, sign-flip test, Holm over "
            "the whole table.", "",
            *table(["", "environment", "x − y", "p", "p (Holm)", ""], rows)]


def exploratory_section(data: StudyData) -> list[str]:
    """The plan's exploratory part: γ' sensitivity as D with its interval, and each agent's
    IQM over every confirmatory (environment, seed); no tests, no verdicts."""
    envs = data.confirmatory
    pairs = [h for h in SENSITIVITY if envs and data.complete(envs, h.x, h.y)]
    agents = [a for a in POWERED_AGENTS if envs and data.complete(envs, a)]
    if not pairs and not agents:
        return []
    d_rows = [[h.x, h.y, *(interval(stats.task_means_ci(differences(data, h, m, envs)), 3)
                           for m in METRICS)] for h in pairs]
    iqm_rows = [[label(a), *(interval(stats.aggregate_iqm_ci(
        [data.scores(e, a, m) for e in envs]), 3) for m in METRICS)] for a in agents]
    loo = [row for h in HYPOTHESES if envs and data.complete(envs, h.x, h.y)
           for row in scores.leave_one_out_rows(
               h.key, f"{h.x} − {h.y}", [e.name for e in envs],
               {m: stats.task_means_ci(differences(data, h, m, envs)) for m in METRICS},
               {m: stats.leave_one_out(differences(data, h, m, envs)) for m in METRICS})]
    return ["## Exploratory (no tests, no verdicts)", "",
            scores.LEAVE_ONE_OUT_INTRO, "",
            *table(["", "pair", "left out", *(f"D {m} [95% CI]" for m in METRICS)], loo),
            "γ' sensitivity: D (as above, seed-paired, 95% interval) of NPV-DQN at γ' 0.5 and "
            "0.9 against NPV-DQN at γ' 0.7 and against DQN.", "",
            *table(["x", "y", *(f"D {m} [95% CI]" for m in METRICS)], d_rows),
            "Each agent's IQM of the normalised score over every confirmatory (environment, "
            "seed), with its stratified-bootstrap 95% interval.", "",
            *table(["agent", *(f"IQM {m} [95% CI]" for m in METRICS)], iqm_rows)]


def admission_section(data: StudyData) -> list[str]:
    rows = []
    for env in data.envs:
        t = data.tuning[env.name]
        study = ([float(np.mean(data.scores(env, "dqn", m))) for m in METRICS]
                 if (env.name, "dqn") in data.runs else [float("nan")] * 2)
        rows.append([env.name, f"`{env.env}`", f"{env.steps:,}", t["chosen"],
                     ", ".join(f"{k}={v}" for k, v in t["settings"].items()) or "start",
                     *(number(v, 3) for v in (t["start"]["final"], t["start"]["auc"],
                                              t["final"], t["auc"], *study)),
                     "yes" if t["admitted"] else "no"])
    return ["## Tuning and admission", "",
            "DQN on the tuning seeds (1000–1004): the start configuration (CleanRL's dqn.py "
            "defaults) at the plan's budget (steps); where it failed the rule (final ≥ 0.5, "
            "auc ≤ 0.9) by its auc alone, shorter budgets (the largest admitted is chosen); "
            "where it failed by its final score, the grid's best point. Settings: what the "
            "chosen point changes.", "",
            "The study's DQN cell (seeds 0 … N−1, the chosen settings) is shown beside: the "
            "rule is read on the tuning seeds, and the study's own seeds show whether it "
            "holds there too.", "",
            *table(["environment", "env", "steps", "chosen", "settings", "start final",
                    "start auc", "final", "auc", "study DQN final", "study DQN auc",
                    "admitted"], rows)]


PER_ENV_INTRO = (
    "Normalised final and auc (mean [95% CI] over seeds); differs: the share of training steps "
    "whose action was not argmax Q (ε-random steps count as not differing); Q: the mean "
    "predicted Q of the taken actions in the last training bin (seed mean); ↑ marks a Q above "
    "the bound that the environment's rewards put on every discounted return (printed under "
    "its heading), which no return can reach.")


def per_env_rows(data: StudyData, env: SuiteEnv) -> list[list[str]]:
    rows = []
    for agent in POWERED_AGENTS:
        run = data.runs.get((env.name, agent))
        if run is None:
            continue
        rows.append([scores.agent_cell(label(agent), run), str(run.config.seeds),
                     interval(stats.mean_ci(data.scores(env, agent, "final")), 3),
                     interval(stats.mean_ci(data.scores(env, agent, "auc")), 3),
                     f"{100 * float(run.summary.get('short_differ_frac', 0.0)):.1f}%",
                     scores.q_cell(run, env_q_bound(env, run.config.gamma))])
    return rows


def env_q_bound(env: SuiteEnv, gamma: float) -> scores.QBound | None:
    """The Q bound of `env` (its rewards in `presets.MAX_REWARDS`), or None."""
    found = MAX_REWARDS.get(env.env)
    return scores.q_bound(found[0], gamma, once=found[1]) if found else None


def per_env_table(data: StudyData, env: SuiteEnv) -> scores.EnvTable:
    entry, tuning = data.normalisation[env.name], data.tuning[env.name]
    kind = "confirmatory" if tuning["admitted"] else "not admitted"
    steps = tuning["settings"].get("steps", env.steps)
    gamma = next(r.config.gamma for (name, _), r in data.runs.items() if name == env.name)
    return scores.EnvTable(f"{env.name} (`{env.env}`, {steps:,} steps, {kind})",
                           f"Random {entry['random']:.3f}; 1 = the reference "
                           f"{entry['best']:.3f} ({entry['best_source']}). "
                           f"{scores.sentence(env.why)} "
                           f"{scores.q_bound_sentence(env_q_bound(env, gamma))}",
                           ["agent", "seeds", "final", "auc", "differs", "Q"],
                           per_env_rows(data, env))


def build_powered_report(data: StudyData, rows: list[TestRow]) -> str:
    quick = bool(data.manifest.get("quick"))
    first = ("**This is a quick study: its verdicts mean nothing; it checks that the pipeline "
             "runs.**" if quick else "# Does a short-horizon selector help? The powered study")
    figures = ([f"![differences]({FIGURES_DIR}/differences.png)", ""] if rows else [])
    lines = [first, "", *answer_section(data, rows), *figures, *tests_section(rows),
             *secondary_section(data), *exploratory_section(data), *admission_section(data),
             *scores.per_env_section(PER_ENV_INTRO,
                                     (per_env_table(data, e) for e in data.envs)),
             f"![curves]({FIGURES_DIR}/per_env.png)", "", *powered_provenance_section(data)]
    return "\n".join(lines) + "\n"


def powered_provenance_section(data: StudyData) -> list[str]:
    m = data.manifest
    versions = m.get("versions", {})
    return ["## Provenance", "",
            f"Commit {m.get('git_commit')}; npvdqn {versions.get('npvdqn')}, jax "
            f"{versions.get('jax')}, gymnax {versions.get('gymnax')}, gymnasium "
            f"{versions.get('gymnasium')}; on {m.get('cpu', '?')}. {compute_sentence(data.out)} "
            "Each run's folder holds its full config.", ""]


def compute_sentence(out: Path) -> str:
    """The study's compute, from its runs' own seconds (summary.json), per stage."""
    stages = {stage: scores.run_seconds(out / stage) for stage in ("tuning", "pilot", "runs")}
    runs, seconds = (sum(v[i] for v in stages.values()) for i in (0, 1))
    parts = ", ".join(f"{name} {n} runs {s / 3600:.1f} h" for name, (n, s) in
                      zip(("tuning", "pilot", "cells"), stages.values(), strict=True))
    return (f"Compute, compile and run seconds summed over its {runs} runs (each on one core): "
            f"{seconds / 3600:.1f} h ({parts}).")


# ---- the figures ----

def differences_figure(rows: list[TestRow], path: Path) -> Path:
    """D with its 95% interval for each hypothesis and metric, against the band ±δ."""
    fig = Figure(figsize=(11, 0.45 * len(HYPOTHESES) + 1.6))
    for ax, metric in zip(fig.subplots(1, 2), METRICS, strict=True):
        chosen = [r for r in rows if r.metric == metric]
        y = np.arange(len(chosen))[::-1]
        est = np.array([r.difference.estimate for r in chosen])
        err = np.array([[r.difference.estimate - r.difference.low,
                         r.difference.high - r.difference.estimate] for r in chosen]).T
        ax.axvspan(-MARGIN, MARGIN, color="0.85", label=f"±δ = {MARGIN}")
        ax.axvline(0, color="k", lw=0.8)
        ax.errorbar(est, y, xerr=err, fmt="o", capsize=3)
        ax.set_yticks(y, [f"{r.hypothesis.key}: {r.hypothesis.x} − {r.hypothesis.y}"
                          for r in chosen] if metric == "final" else [])
        ax.set(title=f"D, {METRICS[metric]}", xlabel="difference of normalised scores")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    return save_figure(fig, path)


def per_env_figure(data: StudyData, path: Path) -> Path:
    """Each environment's mean normalised greedy curve per agent."""
    panels = []
    for env in data.envs:
        curves = []
        for agent in POWERED_AGENTS:
            if (env.name, agent) in data.runs:
                run = data.runs[(env.name, agent)]
                steps, seeds = scores.greedy_curves(run, env.episode_scores)
                mean = scores.normalise(seeds, data.normalisation[env.name]).mean(axis=0)
                curves.append((label(agent), steps, mean))
        if curves:
            kind = "" if data.tuning[env.name]["admitted"] else " (not admitted)"
            panels.append((env.name + kind, curves))
    return curve_panels(panels, path, xlabel="steps", ylabel="normalised greedy score")


def write_powered_report(out: Path) -> Path:
    """report.md of the second study in `out`, from its files alone."""
    data = load(out)
    rows = tests(data)
    folder = figures_folder(out)
    if rows:
        differences_figure(rows, folder / "differences.png")
    per_env_figure(data, folder / "per_env.png")
    return write_report_file(out, build_powered_report(data, rows))
