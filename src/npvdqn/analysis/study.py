"""The core study's report and figures, from its folder alone (`npvdqn study`, `npvdqn report`):
an instance of the study engine (`analysis.spec_report`), its spec `presets.suite_spec(suite)`.

Scores are normalised per environment, (s − random) / (best − random), with the random score
measured by the study (OUT/normalisation.json) and the best one of `presets.SUITES`. Two
per-seed metrics, both normalised: `final`, the mean greedy return of the last evaluation;
`auc`, the mean over all evaluations (the area under the greedy curve over the budget).
Aggregates pool every seed of every environment: the interquartile mean (IQM) with 95%
stratified-bootstrap intervals, the probability of improvement over DQN, performance profiles
and IQM curves over the budget (Agarwal et al. 2021). The hypotheses and their tests are
those of results/study/PLAN.md, written and committed before the study's results existed;
experiments/core.toml is that plan as a file, and nothing here may change it. The engine
writes the tests' and per-environment tables and the curves; this module the answer, the
verdicts, the identical cells, the aggregate, its figures and the settings.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from npvdqn.analysis import measures, stats
from npvdqn.analysis import spec_report as engine
from npvdqn.analysis.markdown import interval, table, write_report_file
from npvdqn.analysis.plots import FIGURES_DIR, figures_folder, save_figure
from npvdqn.analysis.scores import METRICS, greedy_curves, training_minutes
from npvdqn.analysis.spec_report import (
    StudyData,
    TestRow,
    acting_rate,
    differ_rate,
    per_env_figure,
    per_env_section,
    tests,
    tests_section,
)
from npvdqn.experiments.spec import EnvSpec


def env_named(data: StudyData, name: str) -> EnvSpec:
    return next(e for e in data.envs if e.name == name)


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

def per_env_poi(data: StudyData, x: str, y: str, metric: str = "final"
                ) -> dict[str, stats.Interval]:
    return {env.name: stats.probability_of_improvement_ci(data.scores(env, x, metric),
                                                          data.scores(env, y, metric))
            for env in data.envs if (env.name, x) in data.runs and (env.name, y) in data.runs}


def _names(envs: list[str]) -> str:
    return ", ".join(envs) if envs else "none"


def identical_cells(data: StudyData) -> tuple[dict, dict]:
    """Agent pairs, with the environments where their runs are the same run (byte-identical
    episodes and evaluations: e.g. `largest` and DQN with separate networks, where Q' has its
    own network and never acts; or the paper's rule on a 2-action task, where Q' never acts),
    and those where they are different runs whose outcomes are equal."""
    same: dict[tuple[str, str], list[str]] = {}
    equal: dict[tuple[str, str], list[str]] = {}
    for env in (e.name for e in data.envs):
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
    npv, dqn = (stats.aggregate_iqm_ci(data.per_task(a, "final")) for a in ("npv", "dqn"))
    others = len(poi) - len(helps) - len(hurts)
    lines = [f"**The answer.** Over {len(data.envs)} environments and "
             f"{len(data.runs[(data.envs[0].name, 'dqn')].config.seed_list)} seeds, NPV-DQN "
             "(intent, gap) against DQN, per environment (exploratory, uncorrected: the 95% "
             "interval of the probability that NPV-DQN's final score beats DQN's): the interval "
             f"lies above ½ on {_names(helps)} and below ½ on {_names(hurts)}; on "
             + (f"all {others}" if others == len(poi) else f"the other {others}")
             + " it contains ½, so no difference is detected there. On the aggregate IQM of "
             f"normalised final scores NPV-DQN scores {interval(npv)} and DQN {interval(dqn)}: H1 "
             f"{verdicts.get('H1', 'untested')}."]
    controls = [a for a in ("largest", "mix") if data.complete(a)]
    if controls:
        parts = [f"{a} {interval(stats.aggregate_iqm_ci(data.per_task(a, 'final')))}"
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
        env = env_named(data, "discountingchain")
        means = {a: float(np.mean(data.scores(env, a, "final"))) for a in ("npv", "dqn")}
        raw = {a: float(greedy_curves(data.runs[(env.name, a)])[1][:, -1].mean())
               for a in ("npv", "dqn")}
        lines.append(f"On DiscountingChain, built to catch a myopic agent, H3 (NPV scores "
                     f"below DQN) {verdicts['H3']}: NPV-DQN's final greedy return is "
                     f"{raw['npv']:.2f} (normalised {means['npv']:.2f}) and DQN's "
                     f"{raw['dqn']:.2f} ({means['dqn']:.2f}); the 1-step chain pays 1.00, the "
                     "far-sighted one 1.10.")
    if "H4" in verdicts:
        lines.append(f"NPV-DQN as the paper prints it (H4: beats DQN) {verdicts['H4']}.")
    return [" ".join(lines), ""]


def verdicts_section(verdicts: dict[str, str]) -> list[str]:
    """What the plan makes of its tests: each hypothesis holds, does not hold or is reversed."""
    return ["A hypothesis holds when all its tests are supported, is reversed when one is "
            "contradicted.", "", *(f"- **{key}: {verdict}**" for key, verdict in
                                   sorted(verdicts.items())), ""]


def aggregate_section(data: StudyData) -> list[str]:
    rows = []
    for agent in data.agents:
        if not data.complete(agent):
            continue
        final, auc = data.per_task(agent, "final"), data.per_task(agent, "auc")
        poi = (stats.aggregate_poi_ci(final, data.per_task("dqn", "final"))
               if agent != "dqn" and data.complete("dqn") else None)
        rate = np.mean([acting_rate(data.runs[(e.name, agent)]) for e in data.envs])
        differs = np.mean([differ_rate(data.runs[(e.name, agent)]) for e in data.envs])
        rows.append([data.label(agent), interval(stats.aggregate_iqm_ci(final)),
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


def study_settings_section(data: StudyData) -> list[str]:
    rows = [[env, f"`{e['env']}`", f"{e['steps']:,}", f"{e['random']:.3f} ± {e['random_se']:.3f}",
             f"{e['best']:.3f}", e["best_source"]]
            for env, e in data.normalisation.items() if env in {e.name for e in data.envs}]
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
             "pipeline runs.**" if data.manifest.get("quick") else
             f"# Does a short-horizon selector help? The {data.manifest['suite']} study")
    lines = [first, "", *answer_paragraph(data, rows, verdicts),
             f"![aggregate]({FIGURES_DIR}/aggregate.png)", "",
             *tests_section(data, rows), *verdicts_section(verdicts), *identical_section(data),
             *aggregate_section(data),
             f"![profiles]({FIGURES_DIR}/profiles.png)", "",
             f"![sample efficiency]({FIGURES_DIR}/sample_efficiency.png)", "",
             *per_env_section(data),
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
        intervals = [stats.aggregate_iqm_ci(data.per_task(a, metric)) for a in agents]
        y = np.arange(len(agents))[::-1]
        est = np.array([i.estimate for i in intervals])
        err = np.array([[i.estimate - i.low, i.high - i.estimate] for i in intervals]).T
        ax.errorbar(est, y, xerr=err, fmt="o", capsize=3)
        ax.set_yticks(y, [data.label(a) for a in agents] if metric == "final" else [])
        _labelled(ax, f"IQM of the {METRICS[metric]}", "normalised score", "")
    return save_figure(fig, path)


def profiles_figure(data: StudyData, path: Path) -> Path:
    """Performance profiles of the final score: the share of runs scoring above τ."""
    agents = [a for a in data.agents if data.complete(a)]
    pooled = np.concatenate([np.concatenate(data.per_task(a, "final")) for a in agents])
    taus = np.linspace(min(0.0, pooled.min()), max(1.0, pooled.max()), 61)
    ax = Figure(figsize=(7, 4.2)).subplots()
    for agent in agents:
        fraction, low, high = stats.performance_profile(data.per_task(agent, "final"), taus)
        (line,) = ax.plot(taus, fraction, label=data.label(agent), lw=1.3)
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
        curves = [data.curves(env, agent)[1] for env in data.envs]
        points = min(c.shape[1] for c in curves)
        x = np.arange(1, points + 1) / points
        intervals = [stats.aggregate_iqm_ci([c[:, p] for c in curves]) for p in range(points)]
        (line,) = ax.plot(x, [i.estimate for i in intervals], label=data.label(agent), lw=1.3)
        ax.fill_between(x, [i.low for i in intervals], [i.high for i in intervals],
                        color=line.get_color(), alpha=0.15, lw=0)
    _labelled(ax, "Sample efficiency: IQM over the budget", "fraction of the budget",
              "IQM of the normalised greedy score")
    ax.legend(fontsize=7)
    return save_figure(ax.figure, path)


def write_study_report(out: Path) -> Path:
    """report.md and figures/ of the study in `out`, from its files alone."""
    data = engine.load(out)
    folder = figures_folder(out)
    aggregate_figure(data, folder / "aggregate.png")
    profiles_figure(data, folder / "profiles.png")
    sample_efficiency_figure(data, folder / "sample_efficiency.png")
    per_env_figure(data, folder / "per_env.png")
    return write_report_file(out, with_missing_cells(data, build_study_report(data)))


def missing_cells(data: StudyData) -> list[str]:
    """The labels of the study record's cells that hold no finished run."""
    return [label for label, cell in data.manifest.get("cells", {}).items()
            if (cell["env"], cell["agent"]) not in data.runs]


def with_missing_cells(data: StudyData, report: str) -> str:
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
