"""The report of a study run from a spec (`npvdqn study --spec`), from its folder alone.

Per seed, the normalised `final` and `auc` of the greedy evaluations (`analysis.scores`). Each
hypothesis pairs its two agents seed by seed on every environment: D is the mean over the
environments of the per-environment mean difference x − y. A `difference` hypothesis gets the
two-sided sign-flip test of D = 0 beside D's 95% interval; an `equivalence` one the two
one-sided tests (TOST) against ±δ beside D's 90% interval. Holm within each family. The
report: the answer first, the tests, each environment's table, the exploratory section (the
leave-one-environment-out D of every hypothesis, each agent's IQM), figures, provenance.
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
from npvdqn.analysis.spec import SPEC_FILE, EnvSpec, HypothesisSpec, StudySpec, parse_spec
from npvdqn.io.folders import is_complete, read_run
from npvdqn.io.tables import RunResult

STUDY_RECORD = "study.json"
NORMALISATION = "normalisation.json"


@dataclass(frozen=True)
class SpecStudy:
    """A spec study's folder read back: its spec, record, normalisation and finished cells."""

    out: Path
    spec: StudySpec
    manifest: dict
    normalisation: dict
    runs: dict[tuple[str, str], RunResult]

    def scores(self, env: EnvSpec, agent: str, metric: str) -> np.ndarray:
        """One normalised score per seed, in seed order."""
        _, curves = scores.greedy_curves(self.runs[(env.name, agent)])
        normalised = scores.normalise(curves, self.normalisation[env.name])
        return normalised[:, -1] if metric == "final" else normalised.mean(axis=1)

    def complete(self, *agents: str) -> bool:
        return all((e.name, a) in self.runs for e in self.spec.environments for a in agents)


def read_spec_study(out: Path) -> SpecStudy:
    out = Path(out)
    spec = parse_spec(json.loads((out / SPEC_FILE).read_text()))
    manifest = json.loads((out / STUDY_RECORD).read_text())
    runs = {(c["env"], c["agent"]): read_run(out / c["path"])
            for c in manifest.get("cells", {}).values() if is_complete(out / c["path"])}
    return SpecStudy(out, spec, manifest, json.loads((out / NORMALISATION).read_text()), runs)


# ---- the tests ----

@dataclass(frozen=True)
class SpecTest:
    hypothesis: HypothesisSpec
    difference: stats.Interval
    """D with its 95% interval (difference) or its 90% interval (equivalence, beside TOST)."""
    p: float
    p_holm: float = float("nan")

    @property
    def verdict(self) -> str:
        if self.hypothesis.test == "equivalence":
            return ("equivalent (|D| < δ)" if self.p_holm < stats.ALPHA
                    else "not shown equivalent")
        if self.p_holm < stats.ALPHA:
            return "differs: " + ("higher" if self.difference.estimate > 0 else "lower")
        return "no difference found"


def differences(data: SpecStudy, h: HypothesisSpec, metric: str | None = None
                ) -> tuple[np.ndarray, ...]:
    """Per environment, x − y seed by seed, on `metric` (the hypothesis's own by default)."""
    envs, metric = data.spec.environments, metric or h.metric
    return stats.paired_differences([data.scores(e, h.x, metric) for e in envs],
                                    [data.scores(e, h.y, metric) for e in envs])


def spec_tests(data: SpecStudy) -> list[SpecTest]:
    """Every hypothesis whose cells are finished, Holm-adjusted within its family."""
    rows = []
    for h in data.spec.hypotheses:
        if not data.complete(h.x, h.y):
            continue
        d = differences(data, h)
        if h.test == "equivalence":
            rows.append(SpecTest(h, stats.task_means_ci(d, confidence=0.90),
                                 stats.tost_p(d, h.delta)))
        else:
            rows.append(SpecTest(h, stats.task_means_ci(d), stats.sign_flip_p(d)))
    adjusted: dict[int, float] = {}
    for family in {r.hypothesis.family for r in rows}:
        members = [i for i, r in enumerate(rows) if r.hypothesis.family == family]
        for i, p in zip(members, stats.holm([rows[i].p for i in members]), strict=True):
            adjusted[i] = float(p)
    return [SpecTest(r.hypothesis, r.difference, r.p, adjusted[i]) for i, r in enumerate(rows)]


# ---- the report ----

def _label(data: SpecStudy, agent: str) -> str:
    return data.spec.agent(agent).label


def _pair(h: HypothesisSpec) -> str:
    return f"{h.x} − {h.y}"


def answer_section(data: SpecStudy, rows: list[SpecTest]) -> list[str]:
    envs = data.spec.environments
    if not rows:
        return ["**The study is incomplete**: no hypothesis has every cell finished, so none "
                "is tested; run the same command again.", ""]
    seeds = sorted({r.config.seeds for r in data.runs.values()})
    lines = [f"**The answer.** {len(envs)} environment{'s' * (len(envs) != 1)} "
             f"({', '.join(e.name for e in envs)}), {'/'.join(map(str, seeds))} seeds a cell; "
             "D is the mean over the environments of the seed-paired mean difference of "
             "normalised scores (0 = random, 1 = the environment's reference, named in its "
             "table below)."]
    for row in rows:
        h = row.hypothesis
        kind = (f"equivalence within ±{h.delta:g}, 90% interval" if h.test == "equivalence"
                else "difference, 95% interval")
        lines.append(f"{h.key} ({_pair(h)}, {h.metric}, {kind}): D = "
                     f"{interval(row.difference, 3)}, {row.verdict}.")
    return [" ".join(lines), ""]


def tests_section(data: SpecStudy, rows: list[SpecTest]) -> list[str]:
    cells = [[r.hypothesis.key, r.hypothesis.claim, r.hypothesis.metric, _pair(r.hypothesis),
              r.hypothesis.test + (f" (δ = {r.hypothesis.delta:g})"
                                   if r.hypothesis.test == "equivalence" else ""),
              r.hypothesis.family, interval(r.difference, 3), p_value(r.p), p_value(r.p_holm),
              r.verdict] for r in rows]
    return [f"## The hypotheses ({data.spec.name})", "",
            "D: the mean over the environments of the seed-paired mean difference, with its "
            "paired stratified-bootstrap interval: 95% for a difference test (two-sided "
            "sign-flip test of D = 0), 90% for an equivalence test (two one-sided sign-flip "
            "tests against ±δ: equivalent when both reject). Holm within each family at "
            f"α = {stats.ALPHA}.", "",
            *table(["", "claim", "metric", "pair", "test", "family", "D [CI]", "p",
                    "p (Holm)", "verdict"], cells)]


PER_ENV_INTRO = (
    "Raw final: the mean final greedy return over seeds. Normalised final and auc: mean [95% "
    "CI] over seeds. Differs: the share of training steps whose action was not argmax Q "
    "(ε-random steps count as not differing). Q: the mean predicted Q of the taken actions in "
    "the last training bin (seed mean); ↑ marks a Q above the bound that the environment's "
    "rewards put on every discounted return (printed under its heading, where the spec gives "
    "`max_reward`).")


def env_q_bound(env: EnvSpec, gamma: float) -> scores.QBound | None:
    return scores.q_bound(env.max_reward, gamma, once=env.reward_once)


def per_env_table(data: SpecStudy, env: EnvSpec) -> scores.EnvTable:
    entry = data.normalisation[env.name]
    runs = {a.name: data.runs[(env.name, a.name)] for a in data.spec.agents
            if (env.name, a.name) in data.runs}
    rows = [[scores.agent_cell(_label(data, agent), run), str(run.config.seeds),
             number(float(scores.greedy_curves(run)[1][:, -1].mean())),
             interval(stats.mean_ci(data.scores(env, agent, "final")), 3),
             interval(stats.mean_ci(data.scores(env, agent, "auc")), 3),
             f"{100 * float(run.summary.get('short_differ_frac', 0.0)):.1f}%",
             scores.q_cell(run, env_q_bound(env, run.config.gamma))]
            for agent, run in runs.items()]
    gamma = next(iter(runs.values())).config.gamma if runs else data.spec.base.get("gamma", 0.99)
    random = (f"random {entry['random']:.3f} (given by the spec)" if entry.get("given")
              else f"random {entry['random']:.3f} ± {entry['random_se']:.3f} (the uniform "
                   f"random policy over {entry['episodes']:,} episodes)")
    return scores.EnvTable(
        f"{env.name} (`{env.env}`, {env.steps:,} steps)",
        f"0 = {random}; 1 = the reference {entry['best']:.3f} ({entry['best_source']}). "
        f"{scores.q_bound_sentence(env_q_bound(env, gamma))}",
        ["agent", "seeds", "raw final", "final", "auc", "differs", "Q"], rows)


def exploratory_section(data: SpecStudy, rows: list[SpecTest]) -> list[str]:
    """The leave-one-environment-out D of every tested hypothesis (both metrics), and each
    agent's IQM over every (environment, seed): no tests, no verdicts."""
    envs = [e.name for e in data.spec.environments]
    metrics = list(scores.METRICS)
    loo = [row for r in rows for row in scores.leave_one_out_rows(
        r.hypothesis.key, _pair(r.hypothesis), envs,
        {m: stats.task_means_ci(differences(data, r.hypothesis, m)) for m in metrics},
        {m: stats.leave_one_out(differences(data, r.hypothesis, m)) for m in metrics})]
    agents = [a.name for a in data.spec.agents if data.complete(a.name)]
    iqm = [[_label(data, a), *(interval(stats.aggregate_iqm_ci(
        [data.scores(e, a, m) for e in data.spec.environments]), 3) for m in metrics)]
        for a in agents]
    loo_note = ("" if len(envs) > 1 else " With one environment there is nothing left when "
                "it is left out (—).")
    return ["## Exploratory (no tests, no verdicts)", "",
            scores.LEAVE_ONE_OUT_INTRO + loo_note, "",
            *table(["", "pair", "left out", *(f"D {m} [95% CI]" for m in metrics)], loo),
            "Each agent's IQM of the normalised score over every (environment, seed), with "
            "its stratified-bootstrap 95% interval.", "",
            *table(["agent", *(f"IQM {m} [95% CI]" for m in metrics)], iqm)]


def provenance_section(data: SpecStudy) -> list[str]:
    m = data.manifest
    versions = m.get("versions", {})
    seconds = scores.run_seconds(data.out / "runs")
    return ["## Settings and provenance", "",
            f"The spec: `{SPEC_FILE}` in this folder (its base: "
            f"{', '.join(f'{k}={v}' for k, v in data.spec.base.items()) or 'the Config defaults'}"
            "); each cell's config.json holds its full config. Commit "
            f"{m.get('git_commit')}; npvdqn {versions.get('npvdqn')}, jax {versions.get('jax')}; "
            f"on {m.get('cpu', '?')}. Compile and run seconds summed over its {seconds[0]} "
            f"runs: {seconds[1] / 60:.1f} min.", ""]


def build_spec_report(data: SpecStudy, rows: list[SpecTest]) -> str:
    figures = [f"![differences]({FIGURES_DIR}/differences.png)", ""] if rows else []
    lines = [f"# {data.spec.name}", "", *answer_section(data, rows), *figures,
             *tests_section(data, rows),
             *scores.per_env_section(PER_ENV_INTRO, (per_env_table(data, e)
                                                     for e in data.spec.environments)),
             f"![curves]({FIGURES_DIR}/per_env.png)", "",
             *(exploratory_section(data, rows) if rows else []), *provenance_section(data)]
    return "\n".join(lines) + "\n"


# ---- the figures ----

def differences_figure(rows: list[SpecTest], path: Path) -> Path:
    """Each hypothesis's D with its interval, against its ±δ band where it has one."""
    ax = Figure(figsize=(7, 0.45 * len(rows) + 1.6)).subplots()
    y = np.arange(len(rows))[::-1]
    for i, row in zip(y, rows, strict=True):
        d = row.difference
        if row.hypothesis.test == "equivalence":
            ax.fill_betweenx([i - 0.3, i + 0.3], -row.hypothesis.delta, row.hypothesis.delta,
                             color="0.85")
        ax.errorbar([d.estimate], [i], xerr=[[d.estimate - d.low], [d.high - d.estimate]],
                    fmt="o", capsize=3, color="C0")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_yticks(y, [f"{r.hypothesis.key}: {_pair(r.hypothesis)} ({r.hypothesis.metric})"
                      for r in rows])
    ax.set(title="D per hypothesis (grey: ±δ)", xlabel="difference of normalised scores")
    ax.grid(alpha=0.3)
    return save_figure(ax.figure, path)


def per_env_figure(data: SpecStudy, path: Path) -> Path:
    """Each environment's mean normalised greedy curve per agent."""
    panels = []
    for env in data.spec.environments:
        curves = []
        for agent in data.spec.agents:
            if (env.name, agent.name) in data.runs:
                steps, seeds = scores.greedy_curves(data.runs[(env.name, agent.name)])
                mean = scores.normalise(seeds, data.normalisation[env.name]).mean(axis=0)
                curves.append((agent.label, steps, mean))
        panels.append((env.name, curves))
    return curve_panels(panels, path, xlabel="steps", ylabel="normalised greedy score")


def write_spec_report(out: Path) -> Path:
    """report.md and figures/ of the spec study in `out`, from its files alone."""
    data = read_spec_study(out)
    rows = spec_tests(data)
    folder = figures_folder(out)
    if rows:
        differences_figure(rows, folder / "differences.png")
    per_env_figure(data, folder / "per_env.png")
    return write_report_file(out, build_spec_report(data, rows))
