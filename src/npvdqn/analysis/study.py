"""The study's report and figures, from its folder alone (`npvdqn study`, `npvdqn report`).

Scores are normalised per environment, (s − random) / (best − random), with the random score
measured by the study (OUT/normalisation.json) and the best one of `presets.SUITES`. Two
per-seed metrics, both normalised: `final`, the mean greedy return of the last evaluation;
`auc`, the mean over all evaluations (the area under the greedy curve over the budget).
Aggregates pool every seed of every environment: the interquartile mean (IQM) with 95%
stratified-bootstrap intervals, the probability of improvement over DQN, performance profiles
and IQM curves over the budget (Agarwal et al. 2021). The hypotheses and their tests are
those of results/study/PLAN.md, written and committed before the study's results existed;
`HYPOTHESES` is that plan in code, and nothing here may change it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from npvdqn.analysis import measures, stats
from npvdqn.analysis.markdown import interval, number, p_value, table, write_report_file
from npvdqn.analysis.plots import FIGURES_DIR, curve_panels, figures_folder, save_figure
from npvdqn.analysis.scores import (
    METRICS,
    EnvTable,
    agent_cell,
    greedy_curves,
    normalise,
    per_env_section,
    q_bound,
    q_bound_sentence,
    q_cell,
    sentence,
    training_minutes,
)
from npvdqn.io.folders import is_complete, read_run
from npvdqn.io.tables import RunResult
from npvdqn.jobs.presets import AGENTS, MAX_REWARDS, STUDY_MANIFEST, SUITES


@dataclass(frozen=True)
class Hypothesis:
    """One pre-registered claim: agent `x` against agent `y`, in `direction` (+1: x > y),
    on the aggregate IQM of all environments (`env` None) or on one environment's mean."""

    key: str
    claim: str
    x: str
    y: str
    direction: int
    env: str | None = None


HYPOTHESES = (
    Hypothesis("H1", "NPV-DQN (intent, gap) beats DQN", "npv", "dqn", +1),
    Hypothesis("H2a", "the selector matters: NPV-DQN beats the auxiliary-only control",
               "npv", "largest", +1),
    Hypothesis("H2b", "the selector matters: NPV-DQN beats the fixed-mix control",
               "npv", "mix", +1),
    Hypothesis("H3", "NPV-DQN scores below DQN on DiscountingChain (myopia hurts)",
               "npv", "dqn", -1, "discountingchain"),
    Hypothesis("H4", "NPV-DQN as printed beats DQN", "npv-paper", "dqn", +1),
)
"""results/study/PLAN.md's hypotheses. Each is tested on both metrics; the ten tests form one
Holm family at α = 0.05. H2 holds when H2a and H2b both hold."""


@dataclass(frozen=True)
class StudyData:
    """A study folder read back: its record, normalisation and finished cells."""

    out: Path
    manifest: dict
    normalisation: dict
    envs: list[str]
    agents: list[str]
    runs: dict[tuple[str, str], RunResult]

    @property
    def quick(self) -> bool:
        return bool(self.manifest.get("quick"))

    def complete(self, agent: str) -> bool:
        return all((env, agent) in self.runs for env in self.envs)


def load(out: Path) -> StudyData:
    """Every finished cell of the study in `out` (suite order, agents' order)."""
    out = Path(out)
    manifest = json.loads((out / STUDY_MANIFEST).read_text())
    normalisation = json.loads((out / "normalisation.json").read_text())
    runs = {}
    for cell in manifest["cells"].values():
        path = out / cell["path"]
        if is_complete(path):
            runs[(cell["env"], cell["agent"])] = read_run(path)
    suite = [e.name for e in SUITES[manifest["suite"]]]
    envs = [e for e in suite if any(key[0] == e for key in runs)]
    agents = [a for a in AGENTS if any(key[1] == a for key in runs)]
    return StudyData(out, manifest, normalisation, envs, agents, runs)


# ---- the per-seed scores (an episode's score is its return) ----

def normalised(data: StudyData, env: str, values: np.ndarray) -> np.ndarray:
    return normalise(values, data.normalisation[env])


def scores(data: StudyData, env: str, agent: str, metric: str) -> np.ndarray:
    """One normalised score per seed."""
    _, curves = greedy_curves(data.runs[(env, agent)])
    raw = curves[:, -1] if metric == "final" else curves.mean(axis=1)
    return normalised(data, env, raw)


def per_task(data: StudyData, agent: str, metric: str) -> list[np.ndarray]:
    return [scores(data, env, agent, metric) for env in data.envs]


# ---- the tests ----

@dataclass(frozen=True)
class TestRow:
    hypothesis: Hypothesis
    metric: str
    estimate: stats.Interval
    """x − y: the difference of aggregate IQMs, or of one environment's means."""
    p: float
    p_holm: float = float("nan")
    verdict: str = "not supported"


def _test(data: StudyData, h: Hypothesis, metric: str) -> TestRow | None:
    if not (data.complete(h.x) and data.complete(h.y)) or (h.env and h.env not in data.envs):
        return None
    if h.env is None:
        x, y = per_task(data, h.x, metric), per_task(data, h.y, metric)
        return TestRow(h, metric, stats.aggregate_difference_ci(x, y),
                       stats.stratified_permutation_p(x, y))
    x, y = scores(data, h.env, h.x, metric), scores(data, h.env, h.y, metric)
    return TestRow(h, metric, stats.difference_of_means_ci(x, y), stats.permutation_p(x, y))


def tests(data: StudyData) -> list[TestRow]:
    """The pre-registered family, Holm-adjusted, with a verdict per test."""
    rows = [row for h in HYPOTHESES for metric in METRICS if (row := _test(data, h, metric))]
    adjusted = stats.holm([row.p for row in rows])
    return [TestRow(r.hypothesis, r.metric, r.estimate, r.p, float(a),
                    stats.verdict(r.hypothesis.direction, r.estimate.estimate, float(a)))
            for r, a in zip(rows, adjusted, strict=True)]


def hypothesis_verdicts(rows: list[TestRow]) -> dict[str, str]:
    """H1, H2 (H2a and H2b together), H3, H4: holds / does not hold / reversed."""
    groups: dict[str, list[TestRow]] = {}
    for row in rows:
        groups.setdefault(row.hypothesis.key[:2], []).append(row)
    verdicts = {}
    for key, group in groups.items():
        found = [r.verdict for r in group]
        expected = 4 if key == "H2" else 2
        if "contradicted" in found:
            verdicts[key] = "reversed"
        elif len(found) == expected and all(v == "supported" for v in found):
            verdicts[key] = "holds"
        else:
            verdicts[key] = "does not hold"
    return verdicts


# ---- the report ----

def acting_rate(run: RunResult) -> float:
    """The share of training steps on which a short head acted (0 for DQN)."""
    return float(run.summary.get("short_frac", 0.0)) if run.config.algo == "npv" else 0.0


def differ_rate(run: RunResult) -> float:
    """The share of training steps whose action was not argmax Q (ε-random steps excluded):
    a short head's action, or the hyperbolic sum's, that Q would not have taken."""
    return float(run.summary.get("short_differ_frac", 0.0)) if run.config.algo == "npv" else 0.0


def per_env_poi(data: StudyData, x: str, y: str, metric: str = "final"
                ) -> dict[str, stats.Interval]:
    return {env: stats.probability_of_improvement_ci(scores(data, env, x, metric),
                                                     scores(data, env, y, metric))
            for env in data.envs if (env, x) in data.runs and (env, y) in data.runs}


def _names(envs: list[str]) -> str:
    return ", ".join(envs) if envs else "none"


def identical_cells(data: StudyData) -> tuple[dict, dict]:
    """Agent pairs, with the environments where their runs are the same run (byte-identical
    episodes and evaluations: e.g. `largest` and DQN with separate networks, where Q' has its
    own network and never acts; or the paper's rule on a 2-action task, where Q' never acts),
    and those where they are different runs whose outcomes are equal."""
    same: dict[tuple[str, str], list[str]] = {}
    equal: dict[tuple[str, str], list[str]] = {}
    for env in data.envs:
        runs = {a: data.runs[(env, a)] for a in data.agents if (env, a) in data.runs}
        identical = measures.matching_pairs(runs, measures.same_run)
        for pair in identical:
            same.setdefault(pair, []).append(env)
        for pair in measures.matching_pairs(runs, measures.equal_outcomes):
            if pair not in identical:
                equal.setdefault(pair, []).append(env)
    return same, equal


def _pair_lines(pairs: dict, count: int) -> list[str]:
    return [f"- {a} ≡ {b}: {', '.join(envs)}" + (" (all)" if len(envs) == count else "")
            for (a, b), envs in pairs.items()]


def identical_section(data: StudyData) -> list[str]:
    same, equal = identical_cells(data)
    lines = []
    if same:
        lines += ["## Cells that are the same run", "",
                  "These agents' runs wrote byte-identical episodes and evaluations on these "
                  "environments, every seed: their comparison there is zero by construction, "
                  "not by chance.", "", *_pair_lines(same, len(data.envs)), ""]
    if equal:
        lines += ["## Different runs with equal outcomes", "",
                  "These agents trained differently (their actions, losses or Q-values differ "
                  "somewhere) but finished the same episodes and evaluations, every seed, on "
                  "these environments: the task did not separate them at this budget.", "",
                  *_pair_lines(equal, len(data.envs)), ""]
    return lines


def answer_paragraph(data: StudyData, rows: list[TestRow], verdicts: dict[str, str]) -> list[str]:
    """The plain answer at the top: where NPV helps, where it hurts, whether it is the
    selector; every number from the tables below."""
    if not (data.complete("npv") and data.complete("dqn")):
        return ["The study is incomplete: NPV-DQN or DQN lacks environments, so there is no "
                "answer yet.", ""]
    poi = per_env_poi(data, "npv", "dqn")
    helps = [e for e, i in poi.items() if i.low > 0.5]
    hurts = [e for e, i in poi.items() if i.high < 0.5]
    npv, dqn = (stats.aggregate_iqm_ci(per_task(data, a, "final")) for a in ("npv", "dqn"))
    others = len(poi) - len(helps) - len(hurts)
    lines = [f"**The answer.** Over {len(data.envs)} environments and "
             f"{len(data.runs[(data.envs[0], 'dqn')].config.seed_list)} seeds, NPV-DQN "
             "(intent, gap) against DQN, per environment (exploratory, uncorrected: the 95% "
             "interval of the probability that NPV-DQN's final score beats DQN's): the interval "
             f"lies above ½ on {_names(helps)} and below ½ on {_names(hurts)}; on "
             + (f"all {others}" if others == len(poi) else f"the other {others}")
             + " it contains ½, so no difference is detected there. On the aggregate IQM of "
             f"normalised final scores NPV-DQN scores {interval(npv)} and DQN {interval(dqn)}: H1 "
             f"{verdicts.get('H1', 'untested')}."]
    controls = [a for a in ("largest", "mix") if data.complete(a)]
    if controls:
        parts = [f"{a} {interval(stats.aggregate_iqm_ci(per_task(data, a, 'final')))}"
                 for a in controls]
        lines.append(f"Is it the selector? The controls score {', '.join(parts)}: H2 (NPV "
                     f"beats both controls) {verdicts.get('H2', 'untested')}.")
    same = identical_cells(data)[0].get(("dqn", "largest"), [])
    if len(same) == len(data.envs):
        lines.append("The `largest` control is DQN episode for episode on every environment: "
                     "with separate networks Q' cannot change Q when it never acts, so this "
                     "control measures no auxiliary-task effect and H2a compares NPV-DQN with "
                     "DQN again (the shared layout is the one where it could; not run here).")
    if "H3" in verdicts:
        env = "discountingchain"
        means = {a: float(np.mean(scores(data, env, a, "final"))) for a in ("npv", "dqn")}
        raw = {a: float(greedy_curves(data.runs[(env, a)])[1][:, -1].mean())
               for a in ("npv", "dqn")}
        lines.append(f"On DiscountingChain, built to catch a myopic agent, H3 (NPV scores "
                     f"below DQN) {verdicts['H3']}: NPV-DQN's final greedy return is "
                     f"{raw['npv']:.2f} (normalised {means['npv']:.2f}) and DQN's "
                     f"{raw['dqn']:.2f} ({means['dqn']:.2f}); the 1-step chain pays 1.00, the "
                     "far-sighted one 1.10.")
    if "H4" in verdicts:
        lines.append(f"NPV-DQN as the paper prints it (H4: beats DQN) {verdicts['H4']}.")
    return [" ".join(lines), ""]


def tests_section(rows: list[TestRow], verdicts: dict[str, str]) -> list[str]:
    cells = [[r.hypothesis.key, r.hypothesis.claim, METRICS[r.metric],
              f"{r.hypothesis.x} − {r.hypothesis.y}"
              + (f" ({r.hypothesis.env}, means)" if r.hypothesis.env else " (IQMs)"),
              interval(r.estimate, 3), p_value(r.p), p_value(r.p_holm), r.verdict] for r in rows]
    lines = ["## The pre-registered hypotheses (results/study/PLAN.md)", "",
             "Each hypothesis is tested on both metrics; the tests form one Holm family at "
             "α = 0.05 (two-sided permutation tests: of the difference of aggregate IQMs with "
             "the labels permuted within each environment, or of one environment's means). A "
             "hypothesis holds when all its tests are significant in the claimed direction, is "
             "reversed when one is significant in the other direction.", "",
             *table(["", "claim", "metric", "difference", "estimate [95% CI]", "p",
                      "p (Holm)", "test"], cells)]
    lines += [f"- **{key}: {verdict}**" for key, verdict in sorted(verdicts.items())]
    return [*lines, ""]


def aggregate_section(data: StudyData) -> list[str]:
    rows = []
    for agent in data.agents:
        if not data.complete(agent):
            continue
        final, auc = per_task(data, agent, "final"), per_task(data, agent, "auc")
        poi = (stats.aggregate_poi_ci(final, per_task(data, "dqn", "final"))
               if agent != "dqn" and data.complete("dqn") else None)
        rate = np.mean([acting_rate(data.runs[(e, agent)]) for e in data.envs])
        differs = np.mean([differ_rate(data.runs[(e, agent)]) for e in data.envs])
        rows.append([AGENTS[agent].label, interval(stats.aggregate_iqm_ci(final)),
                     interval(stats.aggregate_mean_ci(final)),
                     interval(stats.aggregate_iqm_ci(auc)),
                     interval(poi) if poi else "—", f"{100 * rate:.1f}%",
                     f"{100 * differs:.1f}%"])
    return ["## Aggregate over the suite", "",
            "Normalised scores (0: uniform random policy, 1: the best known score), every seed "
            "of every environment pooled; 95% stratified-bootstrap intervals. P(> DQN): the "
            "probability of improvement of the final score over DQN, averaged over "
            "environments. Q' acted: the share of training steps on which a short head acted; "
            "differs: the share on which the action taken was not argmax Q (hyperbolic acting "
            "lets no single head act, so it shows 0% acted but not 0% differing); both "
            "averaged over environments.", "",
            *table(["agent", "IQM final", "mean final", "IQM AUC", "P(> DQN)", "Q' acted",
                    "differs"], rows)]


PER_ENV_INTRO = (
    "Raw: the mean final greedy return over seeds. Normalised final score: mean, IQM and 95% "
    "bootstrap interval of the mean over seeds. Q' acted, differs: shares of training steps, "
    "as above. Q: the mean predicted Q of the taken actions in the last training bin (seed "
    "mean); ↑ marks a Q above the bound that the environment's rewards put on every discounted "
    "return (printed under its heading), which no return can reach.")
PER_ENV_HEADER = ["agent", "raw final", "final (mean [95% CI])", "final IQM",
                  "AUC (mean [95% CI])", "Q' acted", "differs", "Q"]


def per_env_rows(data: StudyData, env: str) -> list[list[str]]:
    rows = []
    for agent in data.agents:
        if (env, agent) not in data.runs:
            continue
        run = data.runs[(env, agent)]
        _, curves = greedy_curves(run)
        final = scores(data, env, agent, "final")
        rows.append([agent_cell(AGENTS[agent].label, run), number(float(curves[:, -1].mean())),
                     interval(stats.mean_ci(final)), number(float(stats.iqm(final))),
                     interval(stats.mean_ci(scores(data, env, agent, "auc"))),
                     f"{100 * acting_rate(run):.1f}%", f"{100 * differ_rate(run):.1f}%",
                     q_cell(run, env_q_bound(data, env, run.config.gamma))])
    return rows


def env_q_bound(data: StudyData, env: str, gamma: float):
    """The Q bound of `env` (its rewards in `presets.MAX_REWARDS`), or None."""
    found = MAX_REWARDS.get(data.normalisation[env]["env"])
    return q_bound(found[0], gamma, once=found[1]) if found else None


def per_env_table(data: StudyData, env: str) -> EnvTable:
    entry = data.normalisation[env]
    gamma = data.runs[next(k for k in data.runs if k[0] == env)].config.gamma
    return EnvTable(f"{env} (`{entry['env']}`, {entry['steps']:,} steps)",
                    f"Random {entry['random']:.3f}, best {entry['best']:.3f}. "
                    f"{sentence(entry['why'])} {q_bound_sentence(env_q_bound(data, env, gamma))}",
                    PER_ENV_HEADER, per_env_rows(data, env))


def study_settings_section(data: StudyData) -> list[str]:
    rows = [[env, f"`{e['env']}`", f"{e['steps']:,}", f"{e['random']:.3f} ± {e['random_se']:.3f}",
             f"{e['best']:.3f}", e["best_source"]]
            for env, e in data.normalisation.items() if env in data.envs]
    first = data.runs[next(iter(data.runs))].config
    manifest = data.manifest
    wall = manifest.get("last_call", {}).get("wall_seconds")
    return ["## Settings and provenance", "",
            f"Seeds {first.seed_list[0]}–{first.seed_list[-1]} per cell; every other setting "
            "is the Config default (the paper's network, optimiser and replay) for every agent; "
            "each cell's config.json holds its full config. Random: mean ± standard error over "
            "the random-policy episodes of normalisation.json.", "",
            *table(["environment", "env", "steps/seed", "random", "best", "best's source"],
                    rows),
            f"Commit {manifest.get('git_commit')}, npvdqn "
            f"{manifest.get('versions', {}).get('npvdqn', '?')}, jax "
            f"{manifest.get('versions', {}).get('jax', '?')}, on {manifest.get('cpu', '?')}. "
            "Training time summed over cells: "
            f"{training_minutes(manifest):.1f} min; the last `npvdqn study` call took "
            f"{(wall or 0) / 60:.1f} min.", ""]


def build_study_report(data: StudyData) -> str:
    rows = tests(data)
    verdicts = hypothesis_verdicts(rows)
    config = next(iter(data.runs.values())).config
    count = len(data.envs)
    first = (f"**This is a quick study ({config.seeds} seeds, {config.steps:,} steps, {count} "
             f"environment{'s' * (count != 1)}): its verdicts mean nothing; it checks that the "
             "pipeline runs.**" if data.quick else
             f"# Does a short-horizon selector help? The {data.manifest['suite']} study")
    lines = [first, "", *answer_paragraph(data, rows, verdicts),
             f"![aggregate]({FIGURES_DIR}/aggregate.png)", "",
             *tests_section(rows, verdicts), *identical_section(data), *aggregate_section(data),
             f"![profiles]({FIGURES_DIR}/profiles.png)", "",
             f"![sample efficiency]({FIGURES_DIR}/sample_efficiency.png)", "",
             *per_env_section(PER_ENV_INTRO, (per_env_table(data, e) for e in data.envs)),
             f"![curves]({FIGURES_DIR}/per_env.png)", "",
             *study_settings_section(data)]
    return "\n".join(lines)


# ---- the figures ----

def _labelled(ax: Axes, title: str, xlabel: str, ylabel: str) -> None:
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.grid(alpha=0.3)


def aggregate_figure(data: StudyData, path: Path) -> Path:
    """IQM of each agent's normalised scores, both metrics, with 95% stratified intervals."""
    agents = [a for a in data.agents if data.complete(a)]
    fig = Figure(figsize=(11, 0.5 * len(agents) + 1.6))
    for ax, metric in zip(fig.subplots(1, 2), METRICS, strict=True):
        intervals = [stats.aggregate_iqm_ci(per_task(data, a, metric)) for a in agents]
        y = np.arange(len(agents))[::-1]
        est = np.array([i.estimate for i in intervals])
        err = np.array([[i.estimate - i.low, i.high - i.estimate] for i in intervals]).T
        ax.errorbar(est, y, xerr=err, fmt="o", capsize=3)
        ax.set_yticks(y, [AGENTS[a].label for a in agents] if metric == "final" else [])
        _labelled(ax, f"IQM of the {METRICS[metric]}", "normalised score", "")
    return save_figure(fig, path)


def profiles_figure(data: StudyData, path: Path) -> Path:
    """Performance profiles of the final score: the share of runs scoring above τ."""
    agents = [a for a in data.agents if data.complete(a)]
    pooled = np.concatenate([np.concatenate(per_task(data, a, "final")) for a in agents])
    taus = np.linspace(min(0.0, pooled.min()), max(1.0, pooled.max()), 61)
    ax = Figure(figsize=(7, 4.2)).subplots()
    for agent in agents:
        fraction, low, high = stats.performance_profile(per_task(data, agent, "final"), taus)
        (line,) = ax.plot(taus, fraction, label=AGENTS[agent].label, lw=1.3)
        ax.fill_between(taus, low, high, color=line.get_color(), alpha=0.15, lw=0)
    _labelled(ax, "Performance profiles (final score, all environments)", "normalised score τ",
              "fraction of runs > τ")
    ax.legend(fontsize=7)
    return save_figure(ax.figure, path)


def sample_efficiency_figure(data: StudyData, path: Path) -> Path:
    """IQM of the normalised greedy score at each tenth of the budget, 95% stratified bands."""
    agents = [a for a in data.agents if data.complete(a)]
    ax = Figure(figsize=(7, 4.2)).subplots()
    for agent in agents:
        curves = [normalised(data, env, greedy_curves(data.runs[(env, agent)])[1])
                  for env in data.envs]
        points = min(c.shape[1] for c in curves)
        x = np.arange(1, points + 1) / points
        intervals = [stats.aggregate_iqm_ci([c[:, p] for c in curves]) for p in range(points)]
        (line,) = ax.plot(x, [i.estimate for i in intervals], label=AGENTS[agent].label, lw=1.3)
        ax.fill_between(x, [i.low for i in intervals], [i.high for i in intervals],
                        color=line.get_color(), alpha=0.15, lw=0)
    _labelled(ax, "Sample efficiency: IQM over the budget", "fraction of the budget",
              "IQM of the normalised greedy score")
    ax.legend(fontsize=7)
    return save_figure(ax.figure, path)


def per_env_figure(data: StudyData, path: Path) -> Path:
    """Each environment's mean normalised greedy curve per agent."""
    panels = []
    for env in data.envs:
        curves = []
        for agent in data.agents:
            if (env, agent) in data.runs:
                steps, seeds = greedy_curves(data.runs[(env, agent)])
                curves.append((AGENTS[agent].label, steps,
                               normalised(data, env, seeds).mean(axis=0)))
        panels.append((env, curves))
    return curve_panels(panels, path, xlabel="steps", ylabel="normalised greedy score")


def write_study_report(out: Path) -> Path:
    """report.md and figures/ of the study in `out`, from its files alone."""
    data = load(out)
    folder = figures_folder(out)
    aggregate_figure(data, folder / "aggregate.png")
    profiles_figure(data, folder / "profiles.png")
    sample_efficiency_figure(data, folder / "sample_efficiency.png")
    per_env_figure(data, folder / "per_env.png")
    return write_report_file(out, _with_missing_cells(data, build_study_report(data)))


def missing_cells(data: StudyData) -> list[str]:
    """The labels of the study record's cells that hold no finished run."""
    return [label for label, cell in data.manifest.get("cells", {}).items()
            if (cell["env"], cell["agent"]) not in data.runs]


def _with_missing_cells(data: StudyData, report: str) -> str:
    """The report with a line after its first paragraph naming the cells it lacks (each
    left out of every table and test; an agent short of one is left out of the aggregate)."""
    missing = missing_cells(data)
    if not missing:
        return report
    line = (f"**{len(missing)} of {len(data.manifest['cells'])} cells have no finished run "
            f"and are left out of every table** (an agent without all its cells is left out "
            f"of the aggregate): {', '.join(missing)}. Run the study again to train them.")
    print(f"report: {line.replace('**', '')}", flush=True)
    head, sep, rest = report.partition("\n\n")
    return f"{head}\n\n{line}\n\n{rest}" if sep else f"{report}\n\n{line}\n"
