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

from npvdqn.analysis import stats
from npvdqn.analysis.markdown import interval, number, p_value, table
from npvdqn.analysis.plots import FIGURES_DIR, _save
from npvdqn.presets import POWERED_AGENTS, STUDY_MANIFEST, SUITES, SuiteEnv
from npvdqn.results import RunResult, is_complete, read_run

REPORT = "report.md"
METRICS = {"final": "final greedy score", "auc": "area under the greedy curve"}
MARGIN = 0.05
"""The plan's equivalence margin δ (normalised)."""


def greedy_curves(run: RunResult, env: SuiteEnv) -> tuple[np.ndarray, np.ndarray]:
    """(evaluation steps [P], mean episode score per seed and evaluation [S, P])."""
    evals = run.evals.assign(score=env.episode_scores(run.evals["return"].to_numpy(),
                                                      run.evals["length"].to_numpy()))
    table = evals.groupby(["seed", "step"])["score"].mean().unstack("step")
    return table.columns.to_numpy(), table.to_numpy()


def normalise(values, entry: dict) -> np.ndarray:
    return (np.asarray(values, dtype=float) - entry["random"]) / (entry["best"] - entry["random"])


def seed_scores(run: RunResult, env: SuiteEnv, normalisation: dict) -> dict[str, np.ndarray]:
    """{"final": [S], "auc": [S]}: the normalised metrics of each seed, in seed order."""
    _, curves = greedy_curves(run, env)
    normalised = normalise(curves, normalisation[env.name])
    return {"final": normalised[:, -1], "auc": normalised.mean(axis=1)}


@dataclass(frozen=True)
class Hypothesis:
    key: str
    claim: str
    x: str
    y: str


HYPOTHESES = (
    Hypothesis("H1", "NPV-DQN differs from DQN", "npv", "dqn"),
    Hypothesis("H2", "the selector's information matters: NPV differs from random deviation "
               "at its rate", "npv", "perturb"),
    Hypothesis("H3", "the ambiguity signal matters: NPV differs from a fixed-rate short head",
               "npv", "mix"),
    Hypothesis("H4", "the auxiliary task matters: a short head that only learns changes DQN",
               "largest", "dqn"),
    Hypothesis("H5", "plain perturbation matters: random deviation changes the agent with the "
               "auxiliary head", "perturb", "largest"),
)
"""results/study2/PLAN.md's hypotheses, each tested on both metrics."""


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
             "of the per-environment mean difference of normalised scores (1 = the best known "
             f"score, 0 = random); δ = {MARGIN}."]
    for row in rows:
        if row.metric != "final":
            continue
        auc = next(r for r in rows if r.hypothesis is row.hypothesis and r.metric == "auc")
        lines.append(f"{row.hypothesis.key} ({row.hypothesis.x} − {row.hypothesis.y}): final "
                     f"D = {interval(row.difference, 3)}, {row.verdict}; "
                     f"auc D = {interval(auc.difference, 3)}, {auc.verdict}.")
    mde = data.power.get("mde", {})
    lines.append(f"With these seeds the smallest difference the tests find with power 0.8 at "
                 f"Holm's first level is {number(mde.get('final'), 3)} (final) and "
                 f"{number(mde.get('auc'), 3)} (auc).")
    return [" ".join(lines), ""]


def tests_section(rows: list[TestRow]) -> list[str]:
    cells = [[r.hypothesis.key, r.hypothesis.claim, r.metric,
              f"{r.hypothesis.x} − {r.hypothesis.y}", interval(r.difference, 3), p_value(r.p),
              p_value(r.p_holm), interval(r.interval90, 3), p_value(r.p_tost),
              p_value(r.p_tost_holm), r.verdict] for r in rows]
    return ["## The pre-registered hypotheses (results/study2/PLAN.md)", "",
            "D: mean over the confirmatory environments of the seed-paired mean difference, "
            "with its 95% paired stratified-bootstrap interval. p: two-sided sign-flip test "
            "(9,999 draws); TOST: two one-sided sign-flip tests against ±δ, beside D's 90% "
            "interval. Holm within each family of ten.", "",
            *table(["", "claim", "metric", "pair", "D [95% CI]", "p", "p (Holm)",
                     "D [90% CI]", "p TOST", "p TOST (Holm)", "verdict"], cells)]


def secondary_section(data: StudyData) -> list[str]:
    rows = [[h.key, env, number(d, 3), p_value(p), p_value(ph),
             "differs" if ph < stats.ALPHA else "—"] for h, env, d, p, ph in secondary(data)]
    if not rows:
        return []
    return ["## Secondary: per environment, auc (pre-registered)", "",
            "Mean paired difference x − y of the normalised auc, sign-flip test, Holm over "
            "the whole table.", "",
            *table(["", "environment", "x − y", "p", "p (Holm)", ""], rows)]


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


def per_env_section(data: StudyData) -> list[str]:
    lines = ["## Per environment", "",
             "Normalised final and auc (mean [95% CI] over seeds); differs: the share of "
             "training steps whose action was not argmax Q (ε-random steps count as not "
             "differing); Q: the mean predicted Q of the taken actions in the last training "
             "bin (seed mean), against the best return: ↑ marks a Q above it, which no return "
             "can reach where the rewards are never negative.", ""]
    for env in data.envs:
        entry = data.normalisation[env.name]
        rows = []
        for agent in POWERED_AGENTS:
            run = data.runs.get((env.name, agent))
            if run is None:
                continue
            q = float(run.train_log.groupby("seed")["q_mean_long"].last().mean())
            diverged = " (diverged)" if run.summary.get("divergence") else ""
            rows.append([label(agent) + diverged, str(run.config.seeds),
                         interval(stats.mean_ci(data.scores(env, agent, "final")), 3),
                         interval(stats.mean_ci(data.scores(env, agent, "auc")), 3),
                         f"{100 * float(run.summary.get('short_differ_frac', 0.0)):.1f}%",
                         number(q, 2) + (" ↑" if q > entry["best"] else "")])
        kind = "confirmatory" if data.tuning[env.name]["admitted"] else "not admitted"
        steps = data.tuning[env.name]["settings"].get("steps", env.steps)
        lines += [f"### {env.name} (`{env.env}`, {steps:,} steps, {kind})", "",
                  f"Random {entry['random']:.3f}, best {entry['best']:.3f} "
                  f"({entry['best_source']}). {env.why[:1].upper()}{env.why[1:]}.", "",
                  *table(["agent", "seeds", "final", "auc", "differs", "Q"], rows)]
    return lines


def build_report(data: StudyData, rows: list[TestRow]) -> str:
    quick = bool(data.manifest.get("quick"))
    first = ("**This is a quick study: its verdicts mean nothing; it checks that the pipeline "
             "runs.**" if quick else "# Does a short-horizon selector help? The powered study")
    figures = ([f"![differences]({FIGURES_DIR}/differences.png)", ""] if rows else [])
    lines = [first, "", *answer_section(data, rows), *figures, *tests_section(rows),
             *secondary_section(data), *admission_section(data), *per_env_section(data),
             f"![curves]({FIGURES_DIR}/per_env.png)", "", *provenance_section(data)]
    return "\n".join(lines) + "\n"


def provenance_section(data: StudyData) -> list[str]:
    m = data.manifest
    versions = m.get("versions", {})
    train = sum(t["train_seconds"] for t in m.get("train_seconds", {}).values())
    return ["## Provenance", "",
            f"Commit {m.get('git_commit')}; npvdqn {versions.get('npvdqn')}, jax "
            f"{versions.get('jax')}, gymnax {versions.get('gymnax')}, gymnasium "
            f"{versions.get('gymnasium')}; on {m.get('cpu', '?')}. Training time summed over "
            f"every run (tuning, pilot, cells): {train / 60:.1f} min. Each run's folder holds "
            "its full config.", ""]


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
    return _save(fig, path)


def per_env_figure(data: StudyData, path: Path) -> Path:
    """Each environment's mean normalised greedy curve per agent."""
    envs = [e for e in data.envs if any((e.name, a) in data.runs for a in POWERED_AGENTS)]
    columns = max(1, min(3, len(envs)))
    rows = max(1, -(-len(envs) // columns))
    fig = Figure(figsize=(5 * columns, 3.3 * rows))
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax, env in zip(axes, envs, strict=False):
        for agent in POWERED_AGENTS:
            if (env.name, agent) in data.runs:
                steps, curves = greedy_curves(data.runs[(env.name, agent)], env)
                ax.plot(steps, normalise(curves, data.normalisation[env.name]).mean(axis=0),
                        lw=1.2, label=label(agent))
        kind = "" if data.tuning[env.name]["admitted"] else " (not admitted)"
        ax.set(title=env.name + kind, xlabel="steps", ylabel="normalised greedy score")
        ax.grid(alpha=0.3)
    for ax in axes[len(envs):]:
        ax.set_visible(False)
    axes[0].legend(fontsize=6)
    return _save(fig, path)


def write_report(out: Path) -> Path:
    """report.md of the second study in `out`, from its files alone."""
    data = load(out)
    rows = tests(data)
    folder = Path(out) / FIGURES_DIR
    folder.mkdir(exist_ok=True)
    if rows:
        differences_figure(rows, folder / "differences.png")
    per_env_figure(data, folder / "per_env.png")
    path = Path(out) / REPORT
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(build_report(data, rows))
    tmp.replace(path)
    return path
