"""The study engine's analysis: a study folder read back, its tests, tables and figures, and the
report of a study run from a spec (`npvdqn study --spec`), from the folder alone.

Every study is a spec (`experiments.spec`): a spec study keeps its own in the folder; the two
committed studies are instances (experiments/core.toml and powered.toml, read by
`analysis.study` and `analysis.powered`), whose reports add their own answer and sections to
the tables written here. Per seed, the normalised `final`
and `auc` of the greedy evaluations (`analysis.scores`). A `difference` or `equivalence`
hypothesis pairs its two agents seed by seed on every tested environment: D is the mean over
those environments of the per-environment mean difference x − y; `difference` gets the
two-sided sign-flip test of D = 0 beside D's 95% interval, `equivalence` the two one-sided
tests (TOST) against ±δ beside D's 90% interval. A `permutation` hypothesis (the core study's)
tests the difference of aggregate IQMs, or of one environment's means, in its claimed
direction. Holm within each family. A spec study's report: the answer first, the tests, each
environment's table, the exploratory section (the leave-one-environment-out D of every
hypothesis, each agent's IQM), figures, provenance.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from npvdqn.analysis import scores, stats
from npvdqn.analysis.markdown import interval, number, p_value, table, write_report_file
from npvdqn.analysis.plots import FIGURES_DIR, curve_panels, figures_folder, save_figure
from npvdqn.config import SHORT_HORIZON_ALGOS
from npvdqn.experiments.presets import NORMALISATION, STUDY_MANIFEST, TUNING_FILE, suite_spec
from npvdqn.experiments.spec import (
    SPEC_FILE,
    SPEC_TUNING_SEED,
    EnvSpec,
    Hypothesis,
    StudySpec,
    parse_spec,
)
from npvdqn.io.folders import is_complete, read_run
from npvdqn.io.tables import RunResult


@dataclass(frozen=True)
class StudyData:
    """A study folder read back: its spec, record, normalisation and finished cells; `envs`:
    the environments it reports, `tested`: those its tests pool (all of them, unless an
    admission stage left some out); `admitted`: where each learner is admitted, for a spec
    whose agents belong to learners admitted one by one (study 3; empty otherwise), and
    `tested` then every environment where one is."""

    out: Path
    spec: StudySpec
    manifest: dict
    normalisation: dict
    runs: dict[tuple[str, str], RunResult]
    envs: tuple[EnvSpec, ...]
    tested: tuple[EnvSpec, ...]
    admitted: dict[str, tuple[EnvSpec, ...]] = field(default_factory=dict)

    def tested_for(self, *agents: str) -> tuple[EnvSpec, ...]:
        """The tested environments where each of `agents` is admitted: `tested`, unless the
        agents' learners are admitted one by one (`admitted`)."""
        if not self.admitted:
            return self.tested
        learners = {self.spec.agent(a).learner for a in agents}
        return tuple(e for e in self.tested if all(e in self.admitted[n] for n in learners))

    @property
    def agents(self) -> list[str]:
        """The spec's agents that have a finished cell, in the spec's order."""
        return [a.name for a in self.spec.agents if any(k[1] == a.name for k in self.runs)]

    def label(self, agent: str) -> str:
        return self.spec.agent(agent).label

    def raw_curves(self, env: EnvSpec, agent: str) -> tuple[np.ndarray, np.ndarray]:
        """(evaluation steps, mean episode score per seed and evaluation), as measured."""
        return scores.greedy_curves(self.runs[(env.name, agent)],
                                    env.episode_scores if env.score_limit else None)

    def curves(self, env: EnvSpec, agent: str) -> tuple[np.ndarray, np.ndarray]:
        """(evaluation steps, normalised mean episode score per seed and evaluation)."""
        steps, raw = self.raw_curves(env, agent)
        return steps, scores.normalise(raw, self.normalisation[env.name])

    def scores(self, env: EnvSpec, agent: str, metric: str) -> np.ndarray:
        """One normalised score per seed, in seed order: the metric of the normalised curve,
        or (the spec's `normalise = "metric"`) the measured curve's metric normalised, which
        is the same number up to rounding (the core study's report was made so)."""
        if self.spec.normalise == "metric":
            raw = self.raw_curves(env, agent)[1]
            return scores.normalise(raw[:, -1] if metric == "final" else raw.mean(axis=1),
                                    self.normalisation[env.name])
        curves = self.curves(env, agent)[1]
        return curves[:, -1] if metric == "final" else curves.mean(axis=1)

    def per_task(self, agent: str, metric: str) -> list[np.ndarray]:
        """Each of the agent's tested environments' per-seed scores of `agent`."""
        return [self.scores(env, agent, metric) for env in self.tested_for(agent)]

    def complete(self, *agents: str, envs: tuple[EnvSpec, ...] | None = None) -> bool:
        """Whether every one of `envs` (the agents' tested ones) has a finished cell of each
        agent."""
        envs = self.tested_for(*agents) if envs is None else envs
        return all((e.name, a) in self.runs for e in envs for a in agents)


def read_json(path: Path) -> dict:
    """A study's JSON record, or {} where the stage that writes it has not run."""
    return json.loads(path.read_text()) if path.is_file() else {}


def load(out: Path) -> StudyData:
    """The study in `out`, with its spec: the one the folder keeps (spec.json), or its suite's
    (`presets.suite_spec`, the two committed studies). It reports the spec's environments that
    its record has cells of; where an admission stage ran (tuning.json) those it names, and
    its tests pool the admitted ones (per learner, where its agents have learners: tuning.json
    then holds an entry per learner in each environment's)."""
    out = Path(out)
    manifest = read_json(out / STUDY_MANIFEST)
    spec = (parse_spec(json.loads((out / SPEC_FILE).read_text())) if (out / SPEC_FILE).is_file()
            else suite_spec(manifest["suite"]))
    cells = manifest.get("cells", {}).values()
    runs = {(c["env"], c["agent"]): read_run(out / c["path"])
            for c in cells if is_complete(out / c["path"])}
    recorded = {c["env"] for c in cells}
    envs = tuple(e for e in spec.environments if e.name in recorded)
    tested, admitted = envs, {}
    admission = read_json(out / TUNING_FILE)
    if admission:
        envs = tuple(e for e in envs if e.name in admission)
        admitted = {learner: tuple(e for e in envs if admission[e.name][learner]["admitted"])
                    for learner in spec.learners}
        if admitted:
            tested = tuple(e for e in envs if any(e in found for found in admitted.values()))
        else:
            tested = tuple(e for e in envs if admission[e.name]["admitted"])
    return StudyData(out, spec, manifest, read_json(out / NORMALISATION), runs, envs, tested,
                     admitted)


# ---- the tests ----

@dataclass(frozen=True)
class TestRow:
    hypothesis: Hypothesis
    estimate: stats.Interval
    """x − y: D with its 95% interval (difference) or its 90% interval (equivalence, beside
    TOST); the difference of aggregate IQMs, or of one environment's means (permutation)."""
    p: float
    p_holm: float = float("nan")

    @property
    def verdict(self) -> str:
        h = self.hypothesis
        if h.test == "permutation":
            return stats.verdict(h.direction, self.estimate.estimate, self.p_holm)
        if h.test == "equivalence":
            return ("equivalent (|D| < δ)" if self.p_holm < stats.ALPHA
                    else "not shown equivalent")
        if self.p_holm < stats.ALPHA:
            return "differs: " + ("higher" if self.estimate.estimate > 0 else "lower")
        return "no difference found"


def differences(data: StudyData, x: str, y: str, metric: str,
                envs: tuple[EnvSpec, ...] | None = None) -> tuple[np.ndarray, ...]:
    """Per environment (x's and y's tested ones), x − y seed by seed, on `metric`."""
    envs = data.tested_for(x, y) if envs is None else envs
    return stats.paired_differences([data.scores(e, x, metric) for e in envs],
                                    [data.scores(e, y, metric) for e in envs])


def _test(data: StudyData, h: Hypothesis) -> TestRow | None:
    envs = data.tested_for(h.x, h.y)
    if not envs or not data.complete(h.x, h.y, envs=envs) or \
            (h.env and h.env not in {e.name for e in envs}):
        return None
    if h.test == "permutation" and h.env is None:
        x, y = ([data.scores(e, agent, h.metric) for e in envs] for agent in (h.x, h.y))
        return TestRow(h, stats.aggregate_difference_ci(x, y),
                       stats.stratified_permutation_p(x, y))
    if h.test == "permutation":
        env = next(e for e in envs if e.name == h.env)
        x, y = data.scores(env, h.x, h.metric), data.scores(env, h.y, h.metric)
        return TestRow(h, stats.difference_of_means_ci(x, y), stats.permutation_p(x, y))
    d = differences(data, h.x, h.y, h.metric)
    if h.test == "equivalence":
        return TestRow(h, stats.task_means_ci(d, confidence=0.90), stats.tost_p(d, h.delta))
    return TestRow(h, stats.task_means_ci(d), stats.sign_flip_p(d))


def tests(data: StudyData) -> list[TestRow]:
    """Every hypothesis whose cells are finished, Holm-adjusted within its family."""
    rows = [row for h in data.spec.hypotheses if (row := _test(data, h))]
    adjusted: dict[int, float] = {}
    for family in dict.fromkeys(r.hypothesis.family for r in rows):
        members = [i for i, r in enumerate(rows) if r.hypothesis.family == family]
        for i, p in zip(members, stats.holm([rows[i].p for i in members]), strict=True):
            adjusted[i] = float(p)
    return [dataclasses.replace(r, p_holm=adjusted[i]) for i, r in enumerate(rows)]


def pair(h: Hypothesis) -> str:
    return f"{h.x} − {h.y}"


def grouped(rows: list[TestRow]) -> dict[tuple, dict[str, TestRow]]:
    """The rows by (key, metric, x, y), each group's rows by test, in the rows' order."""
    groups: dict[tuple, dict[str, TestRow]] = {}
    for r in rows:
        h = r.hypothesis
        groups.setdefault((h.key, h.metric, h.x, h.y), {})[h.test] = r
    return groups


def verdict(group: dict[str, TestRow]) -> str:
    """One verdict of a hypothesis's tests on one metric: a difference and an equivalence test
    together read as differs / equivalent / both / inconclusive."""
    if set(group) != {"difference", "equivalence"}:
        return "; ".join(r.verdict for r in group.values())
    differs = group["difference"].p_holm < stats.ALPHA
    equivalent = group["equivalence"].p_holm < stats.ALPHA
    sign = group["difference"].estimate.estimate > 0
    if differs and equivalent:
        return f"differs ({'+' if sign else '−'}), by less than δ"
    if differs:
        return "differs: " + ("higher" if sign else "lower")
    return "equivalent (|D| < δ)" if equivalent else "inconclusive"


TEST_COLUMNS = {
    "permutation": ("estimate [95% CI]", "p", "p (Holm)"),
    "difference": ("D [95% CI]", "p", "p (Holm)"),
    "equivalence": ("D [90% CI]", "p TOST", "p TOST (Holm)"),
}
TEST_WORDS = {
    "permutation": "estimate: x − y, the difference of the aggregate IQMs (or of one "
                   "environment's means), with its 95% stratified-bootstrap interval; p: the "
                   "two-sided permutation test of it, the labels permuted within each "
                   "environment ({draws} draws); supported when significant in the claimed "
                   "direction, contradicted when significant in the other.",
    "difference": "D: the mean over the {tested} of the seed-paired mean difference x − y, "
                  "with its 95% paired stratified-bootstrap interval; p: the two-sided "
                  "sign-flip test of D = 0 ({flips} sign flips).",
    "equivalence": "TOST: the two one-sided sign-flip tests of D against ±δ ({deltas}), "
                   "beside D's 90% interval: equivalent when both reject.",
}


def tests_section(data: StudyData, rows: list[TestRow]) -> list[str]:
    """The tests' table: a row per hypothesis and metric, the columns of each test it has."""
    kinds = [k for k in TEST_COLUMNS if any(r.hypothesis.test == k for r in rows)]
    cells = []
    for (key, metric, *_), group in grouped(rows).items():
        h = next(iter(group.values())).hypothesis
        where = (f" ({h.env}, means)" if h.env else " (IQMs)") if h.test == "permutation" else ""
        cells.append([key, h.claim, metric, pair(h) + where])
        for kind in kinds:
            r = group.get(kind)
            cells[-1] += ([interval(r.estimate, 3), p_value(r.p), p_value(r.p_holm)]
                          if r else ["—"] * 3)
        cells[-1].append(verdict(group) + (" †" if h.caveat else ""))
    families = {f: sum(r.hypothesis.family == f for r in rows)
                for f in dict.fromkeys(r.hypothesis.family for r in rows)}
    tested = ("tested environments" if len(data.tested) < len(data.envs) else "environments")
    deltas: dict[float, list[str]] = {}
    for h in (r.hypothesis for r in rows if r.hypothesis.test == "equivalence"):
        keys = deltas.setdefault(h.delta, [])
        keys += [] if h.key in keys else [h.key]
    margins = (f"δ = {next(iter(deltas)):g}" if len(deltas) == 1 else
               ", ".join(f"{', '.join(keys)}: δ = {d:g}" for d, keys in deltas.items()))
    words = " ".join(TEST_WORDS[k].format(tested=tested, draws=f"{stats.N_RESAMPLES:,}",
                                          flips=f"{stats.SIGN_FLIPS:,}", deltas=margins)
                     for k in kinds)
    caveats: dict[str, list[str]] = {}
    for h in dict.fromkeys(r.hypothesis for r in rows if r.hypothesis.caveat):
        keys = caveats.setdefault(h.caveat, [])
        keys += [] if h.key in keys else [h.key]
    heading = (f"## The pre-registered hypotheses ({data.spec.plan})" if data.spec.plan
               else f"## The hypotheses ({data.spec.name})")
    return [heading, "",
            f"{words} Holm within each family at α = {stats.ALPHA} ("
            + ", ".join(f"{name}: {n} test{'s' * (n != 1)}" for name, n in families.items())
            + ").", "",
            *table(["", "claim", "metric", "pair", *(c for k in kinds for c in TEST_COLUMNS[k]),
                    "verdict"], cells),
            *(f"† {' and '.join(keys)}: {caveat}." for caveat, keys in caveats.items()),
            *([""] if caveats else [])]


# ---- each environment's table ----

def acting_rate(run: RunResult) -> float:
    """The share of training steps on which a short head acted (0 with one head)."""
    return (float(run.summary.get("short_frac", 0.0))
            if run.config.algo in SHORT_HORIZON_ALGOS else 0.0)


def differ_rate(run: RunResult) -> float:
    """The share of training steps whose action was not the long head's (ε-random steps
    excluded): a short head's action, or the hyperbolic sum's, that Q would not have taken;
    for PPO, one that differs from the long policy's own draw."""
    return (float(run.summary.get("short_differ_frac", 0.0))
            if run.config.algo in SHORT_HORIZON_ALGOS else 0.0)


def q_bound(env: EnvSpec, gamma: float) -> scores.QBound | None:
    return scores.q_bound(env.max_reward, gamma, once=env.reward_once)


def _final_ci(data: StudyData, env: EnvSpec, agent: str, run: RunResult) -> str:
    return interval(stats.mean_ci(data.scores(env, agent, "final")), data.spec.digits)


def _auc_ci(data: StudyData, env: EnvSpec, agent: str, run: RunResult) -> str:
    return interval(stats.mean_ci(data.scores(env, agent, "auc")), data.spec.digits)


Column = Callable[[StudyData, EnvSpec, str, RunResult], str]
COLUMNS: dict[str, Column] = {
    "seeds": lambda data, env, agent, run: str(run.config.seeds),
    "raw final": lambda data, env, agent, run: number(
        float(scores.greedy_curves(run)[1][:, -1].mean())),
    "final": _final_ci,
    "final (mean [95% CI])": _final_ci,
    "final IQM": lambda data, env, agent, run: number(
        float(stats.iqm(data.scores(env, agent, "final")))),
    "auc": _auc_ci,
    "AUC (mean [95% CI])": _auc_ci,
    "Q' acted": lambda data, env, agent, run: f"{100 * acting_rate(run):.1f}%",
    "differs": lambda data, env, agent, run: f"{100 * differ_rate(run):.1f}%",
    "Q": lambda data, env, agent, run: scores.q_cell(run, q_bound(env, run.config.gamma)),
}
"""The per-environment columns, by header (`spec.PER_ENV_COLUMNS`; the spec's `[report]
columns` chooses them): raw final is the mean final greedy return over seeds, the others the
normalised scores (mean [95% CI] over seeds, or IQM), the shares of training steps and the
last bin's predicted Q."""
COLUMN_WORDS = {
    "raw final": "raw final: the mean final greedy return over seeds",
    "final": "final and auc: the normalised scores, mean [95% CI] over seeds",
    "final (mean [95% CI])": "final and AUC: the normalised scores, mean [95% CI] over seeds",
    "final IQM": "final IQM: their interquartile mean",
    "Q' acted": "Q' acted: the share of training steps on which a short head acted",
    "differs": "differs: the share of training steps whose action was not argmax Q (ε-random "
               "steps count as not differing)",
    "Q": "Q: the mean predicted Q of the taken actions in the last training bin (seed mean); "
         "↑ marks a Q above the bound that the environment's rewards put on every discounted "
         "return (printed under its heading), which no return can reach",
}


def per_env_rows(data: StudyData, env: EnvSpec) -> list[list[str]]:
    return [[scores.agent_cell(data.label(agent), data.runs[(env.name, agent)]),
             *(COLUMNS[c](data, env, agent, data.runs[(env.name, agent)])
               for c in data.spec.columns)]
            for agent in data.agents if (env.name, agent) in data.runs]


def _admission_note(data: StudyData, env: EnvSpec) -> str:
    """", confirmatory" or ", not admitted" where an admission stage chose some environments;
    with learners admitted one by one, ", not admitted: LEARNER, …" where one is not."""
    if data.admitted:
        outside = [learner for learner, envs in data.admitted.items() if env not in envs]
        return f", not admitted: {', '.join(outside)}" if outside else ""
    if len(data.tested) == len(data.envs):
        return ""
    return ", confirmatory" if env in data.tested else ", not admitted"


def per_env_table(data: StudyData, env: EnvSpec) -> scores.EnvTable:
    entry = data.normalisation[env.name]
    runs = [r for (name, _), r in data.runs.items() if name == env.name]
    config = runs[0].config if runs else data.spec.config(env, data.spec.agents[0], seeds=1)
    kind = _admission_note(data, env)
    random = (f"random {entry['random']:.3f} (given by the spec)" if entry.get("given")
              else f"random {entry['random']:.3f} ± {entry['random_se']:.3f} (the uniform "
                   f"random policy over {entry['episodes']:,} episodes)")
    why = f"{scores.sentence(env.why)} " if env.why else ""
    return scores.EnvTable(
        f"{env.name} (`{env.env}`, {config.steps:,} steps{kind})",
        f"0 = {random}; 1 = the reference {entry['best']:.3f} ({entry['best_source']}). "
        f"{why}{scores.q_bound_sentence(q_bound(env, config.gamma))}",
        ["agent", *data.spec.columns], per_env_rows(data, env))


def per_env_section(data: StudyData) -> list[str]:
    words = [COLUMN_WORDS[c] for c in data.spec.columns if c in COLUMN_WORDS]
    return scores.per_env_section(scores.sentence("; ".join(words)),
                                  (per_env_table(data, e) for e in data.envs))


def tuning_section(data: StudyData) -> list[str]:
    """The tuning stage's table, where the spec has one: each grid point's mean normalised
    final and auc for the tuned agent on each environment, and the point chosen."""
    tuning, record = data.spec.tuning, read_json(data.out / TUNING_FILE)
    if tuning is None or not record:
        return []
    rows = [[env.name, point["point"], ", ".join(f"{k}={v}" for k, v in point["settings"].items())
             or "—", number(point["final"], 3), number(point["auc"], 3),
             "**chosen**" if point["point"] == record[env.name]["chosen"] else ""]
            for env in data.envs if env.name in record for point in record[env.name]["grid"]]
    return ["## Tuning", "",
            f"`{tuning.agent}` on each grid point, {tuning.seeds} seed(s) from seed "
            f"{SPEC_TUNING_SEED} (`tuning/<env>/grid-<i>/`); each environment's point of "
            f"the highest mean normalised {tuning.metric} (the first on a tie) is every "
            "agent's there (tuning.json).", "",
            *table(["environment", "point", "settings", "final", "auc", ""], rows)]


def per_env_figure(data: StudyData, path: Path) -> Path:
    """Each environment's mean normalised greedy curve per agent."""
    panels = []
    for env in data.envs:
        curves = [(data.label(agent), *data.curves(env, agent)) for agent in data.agents
                  if (env.name, agent) in data.runs]
        if curves:
            kind = "" if env in data.tested else " (not admitted)"
            panels.append((env.name + kind, [(name, steps, seeds.mean(axis=0))
                                             for name, steps, seeds in curves]))
    return curve_panels(panels, path, xlabel="steps", ylabel="normalised greedy score")


# ---- the exploratory section, the differences figure ----

def exploratory_section(data: StudyData, rows: list[TestRow]) -> list[str]:
    """The leave-one-environment-out D of every hypothesis tested on D (both metrics), D of
    the spec's exploratory pairs, and each agent's IQM over every (environment, seed) it is
    tested on: no tests, no verdicts."""
    metrics = list(scores.METRICS)
    hypotheses = {(r.hypothesis.key, r.hypothesis.x, r.hypothesis.y): r.hypothesis
                  for r in rows if r.hypothesis.test != "permutation"}
    loo = [row for h in hypotheses.values() for row in scores.leave_one_out_rows(
        h.key, pair(h), [e.name for e in data.tested_for(h.x, h.y)],
        {m: stats.task_means_ci(differences(data, h.x, h.y, m)) for m in metrics},
        {m: stats.leave_one_out(differences(data, h.x, h.y, m)) for m in metrics})]
    pairs = [[x, y, *(interval(stats.task_means_ci(differences(data, x, y, m)), 3)
                      for m in metrics)]
             for x, y in data.spec.exploratory if data.tested_for(x, y) and data.complete(x, y)]
    iqm = [[data.label(a), *(interval(stats.aggregate_iqm_ci(data.per_task(a, m)), 3)
                             for m in metrics)]
           for a in data.agents if data.tested_for(a) and data.complete(a)]
    if not loo and not pairs and not iqm:
        return []
    alone = any(len(data.tested_for(h.x, h.y)) == 1 for h in hypotheses.values())
    note = (" With one environment there is nothing left when it is left out (—)." if alone
            else "")
    where = "tested " if len(data.tested) < len(data.envs) else ""
    return ["## Exploratory (no tests, no verdicts)", "",
            *([scores.LEAVE_ONE_OUT_INTRO + note, "",
               *table(["", "pair", "left out", *(f"D {m} [95% CI]" for m in metrics)], loo)]
              if loo else []),
            *(["The exploratory pairs: D (as above, seed-paired, 95% interval), without a "
               "test.", "", *table(["x", "y", *(f"D {m} [95% CI]" for m in metrics)], pairs)]
              if pairs else []),
            f"Each agent's IQM of the normalised score over every {where}(environment, seed), "
            "with its stratified-bootstrap 95% interval.", "",
            *table(["agent", *(f"IQM {m} [95% CI]" for m in metrics)], iqm)]


def differences_figure(rows: list[TestRow], path: Path) -> Path:
    """Each hypothesis's D with its interval (the difference test's where it has one), per
    metric, against the band ±δ where it has an equivalence test."""
    groups = [g for g in grouped(rows).values() if "permutation" not in g]
    metrics = [m for m in scores.METRICS
               if any(next(iter(g.values())).hypothesis.metric == m for g in groups)]
    per_metric = max(sum(next(iter(g.values())).hypothesis.metric == m for g in groups)
                     for m in metrics)
    fig = Figure(figsize=(5.5 * len(metrics), 0.45 * per_metric + 1.6))
    for ax, metric in zip(np.atleast_1d(fig.subplots(1, len(metrics))), metrics, strict=True):
        chosen = [g for g in groups if next(iter(g.values())).hypothesis.metric == metric]
        y = np.arange(len(chosen))[::-1]
        for i, group in zip(y, chosen, strict=True):
            if "equivalence" in group:
                delta = group["equivalence"].hypothesis.delta
                ax.fill_betweenx([i - 0.3, i + 0.3], -delta, delta, color="0.85")
            d = group.get("difference", group.get("equivalence")).estimate
            ax.errorbar([d.estimate], [i], xerr=[[d.estimate - d.low], [d.high - d.estimate]],
                        fmt="o", capsize=3, color="C0")
        ax.axvline(0, color="k", lw=0.8)
        ax.set_yticks(y, [f"{h.key}: {pair(h)}" for h in
                          (next(iter(g.values())).hypothesis for g in chosen)])
        ax.set(title=f"D, {scores.METRICS[metric]} (grey: ±δ)",
               xlabel="difference of normalised scores")
        ax.grid(alpha=0.3)
    return save_figure(fig, path)


# ---- a spec study's report ----

def answer_section(data: StudyData, rows: list[TestRow]) -> list[str]:
    envs = data.envs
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
        kind = {"equivalence": f"equivalence within ±{h.delta:g}, 90% interval",
                "difference": "difference, 95% interval",
                "permutation": "directional permutation test, 95% interval"}[h.test]
        lines.append(f"{h.key} ({pair(h)}, {h.metric}, {kind}): D = "
                     f"{interval(row.estimate, 3)}, {row.verdict}.")
    return [" ".join(lines), ""]


def provenance_section(data: StudyData) -> list[str]:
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


def build_spec_report(data: StudyData, rows: list[TestRow]) -> str:
    figures = [f"![differences]({FIGURES_DIR}/differences.png)", ""] if rows else []
    lines = [f"# {data.spec.name}", "", *answer_section(data, rows), *figures,
             *tests_section(data, rows), *per_env_section(data),
             f"![curves]({FIGURES_DIR}/per_env.png)", "", *tuning_section(data),
             *(exploratory_section(data, rows) if rows else []), *provenance_section(data)]
    return "\n".join(lines) + "\n"


def write_spec_report(out: Path) -> Path:
    """report.md and figures/ of the spec study in `out`, from its files alone."""
    data = load(out)
    rows = tests(data)
    folder = figures_folder(out)
    if rows:
        differences_figure(rows, folder / "differences.png")
    per_env_figure(data, folder / "per_env.png")
    return write_report_file(out, build_spec_report(data, rows))
