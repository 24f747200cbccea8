"""The second study's report (results/study2/PLAN.md), from its folder alone: an instance of
the study engine (`analysis.spec_report`), its spec `presets.POWERED_SPEC` (powered.toml).

Per seed, two normalised metrics of the greedy evaluations: `final` (the last evaluation's
mean episode score) and `auc` (the mean over the evaluations). An episode's score is its return,
or its speed where the environment says so (`SuiteEnv.episode_scores`). The hypotheses pair
agents by seed; each gets a sign-flip difference test and an equivalence test (TOST) with the
plan's margin, Holm-corrected within each family (`npvdqn.analysis.stats`). The engine writes
the tests, the per-environment tables, the exploratory section and the figures; this module
the answer, the secondary tests, the admission and the provenance, from the stages' files
(tuning.json, pilot.json, power.json).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from npvdqn.analysis import scores, stats
from npvdqn.analysis import spec_report as engine
from npvdqn.analysis.markdown import interval, number, p_value, table, write_report_file
from npvdqn.analysis.plots import FIGURES_DIR, figures_folder
from npvdqn.analysis.scores import METRICS
from npvdqn.analysis.spec_report import (
    StudyData,
    TestRow,
    differences_figure,
    exploratory_section,
    grouped,
    per_env_figure,
    per_env_section,
    tests,
    tests_section,
    verdict,
)
from npvdqn.experiments.presets import POWER_FILE, POWERED_SPEC, TUNING_FILE
from npvdqn.experiments.spec import StudySpec

MARGIN = POWERED_SPEC.delta
"""The plan's equivalence margin δ (normalised)."""


def pairs(spec: StudySpec) -> tuple[tuple[str, str, str], ...]:
    """Each hypothesis's (key, x, y), in the plan's order."""
    return tuple(dict.fromkeys((h.key, h.x, h.y) for h in spec.hypotheses))


def stage(data: StudyData, name: str) -> dict:
    """One stage's record: `presets.TUNING_FILE`, `PILOT_FILE` or `POWER_FILE`."""
    return engine.read_json(data.out / name)


def secondary(data: StudyData) -> list[tuple[str, str, float, float, float]]:
    """Per confirmatory environment (the hypothesis's), each hypothesis's auc difference: (key,
    env, mean difference, p, Holm-adjusted p over the whole family)."""
    rows = []
    for key, x, y in pairs(data.spec):
        for env in data.tested_for(x, y):
            if data.complete(x, y, envs=(env,)):
                (d,) = engine.differences(data, x, y, "auc", (env,))
                rows.append((key, env.name, float(d.mean()), stats.sign_flip_p([d])))
    holm = stats.holm([r[3] for r in rows]) if rows else []
    return [(*r, float(a)) for r, a in zip(rows, holm, strict=True)]


# ---- the report ----

def answer_section(data: StudyData, rows: list[TestRow]) -> list[str]:
    envs = data.tested
    if not rows:
        return ["**The study is incomplete**: not every cell of the confirmatory environments "
                "exists yet, so no hypothesis is tested.", ""]
    lines = [f"**The answer.** {len(envs)} of {len(data.envs)} candidate environments admitted "
             f"(DQN learns there: {', '.join(e.name for e in envs)}), "
             f"{stage(data, POWER_FILE).get('seeds')} seeds per cell; D is the mean over those "
             "environments of the per-environment mean difference of normalised scores (0 = "
             "random, 1 = the environment's reference score, named in its table below"
             f"{above_reference(data)}); δ = {MARGIN}."]
    lines += hypothesis_sentences(rows)
    mde = stage(data, POWER_FILE).get("mde", {})
    lines.append(f"With these seeds the smallest difference the tests find with power 0.8 at "
                 f"Holm's first level is {number(mde.get('final'), 3)} (final) and "
                 f"{number(mde.get('auc'), 3)} (auc).")
    return [" ".join(lines), ""]


def hypothesis_sentences(rows: list[TestRow], where: dict[str, str] | None = None
                         ) -> list[str]:
    """"KEY (x − y[, where]): final D = …, verdict; auc D = …, verdict." for each hypothesis
    tested on both metrics, `where[KEY]` saying over what where given."""
    lines = []
    groups = grouped(rows)
    for (key, metric, x, y), group in groups.items():
        if metric != "final":
            continue
        auc = groups[(key, "auc", x, y)]
        caveat = group["difference"].hypothesis.caveat
        over = f", {where[key]}" if where and key in where else ""
        lines.append(f"{key} ({x} − {y}{over}): final D = "
                     f"{interval(group['difference'].estimate, 3)}, {verdict(group)}; "
                     f"auc D = {interval(auc['difference'].estimate, 3)}, {verdict(auc)}"
                     + (f" ({caveat})." if caveat else "."))
    return lines


def above_reference(data: StudyData) -> str:
    """"; it is not a best where … exceeds 1: ENV (agent score, …)", or "" where none does."""
    found = []
    for env in data.envs:
        means = {a: float(np.mean(data.scores(env, a, "final"))) for a in data.agents
                 if (env.name, a) in data.runs}
        above = [f"{a} {v:.3f}" for a, v in means.items() if v > 1]
        if above:
            found.append(f"{env.name} ({', '.join(above)})")
    return ("; it is not a best where an agent's mean final exceeds 1: " + "; ".join(found)
            if found else "")


def secondary_section(data: StudyData) -> list[str]:
    rows = [[key, env, number(d, 3), p_value(p), p_value(ph),
             "differs" if ph < stats.ALPHA else "—"] for key, env, d, p, ph in secondary(data)]
    if not rows:
        return []
    return ["## Secondary: per environment, auc (pre-registered)", "",
            "Mean paired difference x − y of the normalised auc, sign-flip test, Holm over "
            "the whole table.", "",
            *table(["", "environment", "x − y", "p", "p (Holm)", ""], rows)]


def admission_section(data: StudyData) -> list[str]:
    rows = []
    tuning = stage(data, TUNING_FILE)
    for env in data.envs:
        t = tuning[env.name]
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


def build_powered_report(data: StudyData, rows: list[TestRow]) -> str:
    quick = bool(data.manifest.get("quick"))
    first = ("**This is a quick study: its verdicts mean nothing; it checks that the pipeline "
             "runs.**" if quick else "# Does a short-horizon selector help? The powered study")
    figures = ([f"![differences]({FIGURES_DIR}/differences.png)", ""] if rows else [])
    lines = [first, "", *answer_section(data, rows), *figures, *tests_section(data, rows),
             *secondary_section(data), *exploratory_section(data, rows),
             *admission_section(data), *per_env_section(data),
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


def write_staged_report(out: Path, build: Callable[[StudyData, list[TestRow]], str]
                        ) -> Path:
    """report.md and figures/ of a staged study in `out` (the second study, study 3), from its
    files alone: `build(data, rows)` writes the text around the engine's test rows."""
    data = engine.load(out)
    rows = tests(data)
    folder = figures_folder(out)
    if rows:
        differences_figure(rows, folder / "differences.png")
    per_env_figure(data, folder / "per_env.png")
    return write_report_file(out, build(data, rows))


def write_powered_report(out: Path) -> Path:
    """report.md and figures/ of the second study in `out`, from its files alone."""
    return write_staged_report(out, build_powered_report)
