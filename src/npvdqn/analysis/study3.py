"""Study 3's report (results/study3/PLAN.md), from its folder alone: an instance of the study
engine (`analysis.spec_report`), its spec `presets.STUDY3_SPEC` (study3.toml).

Each hypothesis pairs two agents of one learner seed by seed over the environments where that
learner is admitted: a sign-flip difference test and an equivalence test (TOST) with the plan's
margin, Holm within each family of twelve (`npvdqn.analysis.stats`). The engine writes the
tests, the per-environment tables, the exploratory section and the figures; the powered
study's report the secondary family, the answer's sentences and the compute; this module the
answer, the admission of each learner, the comparison with the powered study's `dqn` and `npv`
cells, H5's and H6's discounts and the commits, from the stages' files (tuning.json,
power.json, discounts.json, reuse.json).
"""

from __future__ import annotations

from pathlib import Path

from npvdqn.analysis import spec_report as engine
from npvdqn.analysis.markdown import number, table
from npvdqn.analysis.plots import FIGURES_DIR
from npvdqn.analysis.powered import (
    above_reference,
    hypothesis_sentences,
    pairs,
    powered_provenance_section,
    secondary_section,
    stage,
    write_staged_report,
)
from npvdqn.analysis.spec_report import (
    StudyData,
    TestRow,
    exploratory_section,
    per_env_section,
    tests_section,
)
from npvdqn.experiments.presets import (
    DISCOUNTS_FILE,
    POWER_FILE,
    REUSE_FILE,
    STUDY3_SPEC,
    STUDY3_TUNING_SEED,
    STUDY3_TUNING_SEEDS,
    TUNING_FILE,
)

MARGIN = STUDY3_SPEC.delta


def _settings(settings: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in settings.items()) or "start"


def answer_section(data: StudyData, rows: list[TestRow]) -> list[str]:
    if not rows:
        return ["**The study is incomplete**: no hypothesis has every cell of its learner's "
                "admitted environments yet, so none is tested.", ""]
    power = stage(data, POWER_FILE)
    # The baseline agent of each learner carries the learner's name (dqn, rainbow, ppo).
    admitted = "; ".join(f"{data.label(learner)} on {len(envs)} "
                         f"({', '.join(e.name for e in envs) or 'none'})"
                         for learner, envs in data.admitted.items())
    tested = {r.hypothesis.key for r in rows}
    over = {key: f"{len(data.tested_for(x, y))} environments" for key, x, y in pairs(data.spec)}
    untested = [key for key, *_ in pairs(data.spec) if key not in tested]
    lines = [f"**The answer.** Of {len(data.envs)} environments each learner is admitted "
             f"(the plan's rule on its tuning seeds) on: {admitted}. "
             f"{power.get('seeds')} seeds per cell where its learner is admitted; D is the mean "
             "over a hypothesis's environments (its learner's admitted ones) of the "
             "per-environment mean difference of normalised scores (0 = random, 1 = the "
             "environment's reference score, named in its table below"
             f"{above_reference(data)}); δ = {MARGIN}.",
             *hypothesis_sentences(rows, over)]
    if untested:
        lines.append(f"{', '.join(untested)}: not tested, their learner is admitted on no "
                     "environment (reported per environment only).")
    mde = [f"{key} {number(h['mde']['final'], 3)} (final), {number(h['mde']['auc'], 3)} (auc)"
           for key, h in power.get("hypotheses", {}).items() if h["variances"]]
    lines.append(f"With these seeds the smallest difference each hypothesis's tests find with "
                 f"power 0.8 at Holm's first level (α/12) is {'; '.join(mde)}"
                 + (f"; the rule's N reaches its cap of {power.get('max')} seeds, at which "
                    "some hypothesis's MDE is above δ." if power.get("capped") else "."))
    return [" ".join(lines), ""]


def admission_section(data: StudyData) -> list[str]:
    tuning = stage(data, TUNING_FILE)
    rows, points = [], []
    for env in data.envs:
        for learner, entry in tuning[env.name].items():
            start = entry.get("start", {})
            rows.append([env.name, data.label(learner), number(start.get("final"), 3),
                         number(start.get("auc"), 3), entry["chosen"],
                         _settings(entry["settings"]), number(entry["final"], 3),
                         number(entry["auc"], 3), "yes" if entry["admitted"] else "no"])
            points += [[env.name, data.label(learner), p["point"], _settings(p["settings"]),
                        number(p["final"], 3), number(p["auc"], 3),
                        "**chosen**" if p["point"] == entry["chosen"] else ""]
                       for p in entry.get("grid", [])]
            points += [[env.name, data.label(learner), p["point"], _settings(p["settings"]),
                        "—", "—", f"not tried: {p['why']}"] for p in entry.get("not_tried", [])]
    last = STUDY3_TUNING_SEED + STUDY3_TUNING_SEEDS - 1
    return ["## Tuning and admission", "",
            "A learner is admitted on an environment where its mean normalised final score "
            "is ≥ 0.5 and its auc ≤ 0.9 on its tuning seeds. DQN's settings and admission are "
            "the powered study's (results/study2/tuning.json, seeds 1000–1004; its start is not "
            "repeated here), not tuned again. Rainbow and PPO train their start configuration "
            f"on seeds {STUDY3_TUNING_SEED}–{last}; where it failed the rule by its final score "
            "only, the learner's 4-point grid, whose best final (ties: auc, then the listed "
            "order) is chosen if it is admitted. Settings: what the chosen point changes.", "",
            *table(["environment", "learner", "start final", "start auc", "chosen",
                    "settings", "final", "auc", "admitted"], rows),
            *(["The grid points tried (a point whose run is the start's is the start's run; "
               "one that is no valid run there is not tried, and says why):", "",
               *table(["environment", "learner", "point", "settings", "final", "auc", ""],
                      points)] if points else [])]


def reuse_section(data: StudyData) -> list[str]:
    record = engine.read_json(data.out / REUSE_FILE)
    if not record:
        return []

    def cell(entry: dict) -> str:
        if entry["identical"]:
            return "identical"
        seeds = (f"; {entry['seeds']} seeds against its {entry['committed_seeds']}"
                 if entry["seeds"] != entry["committed_seeds"] else "")
        return f"differs ({', '.join(entry['differing'])}{seeds})"

    rows = [[env, *(cell(agents[a]) for a in agents)] for env, agents in record.items()]
    agents = list(next(iter(record.values())))
    return ["## The powered study's cells", "",
            "The plan re-uses the powered study's committed `dqn` and `npv` cells only where "
            "this study's code reproduces them bit for bit, and trains an agent again on "
            "every seed where it does not. This study trains both like every other agent, on "
            "its own seeds, and compares each cell's CSVs (episodes, evals, train_log) with "
            "the committed cell's bytes (results/study2/runs/<env>/<agent>): the tests use "
            "this study's cells in every case.", "",
            *table(["environment", *agents], rows)]


def discount_section(data: StudyData) -> list[str]:
    """H5's and H6's discounts at each evaluation (discounts.json): each DQN agent's, long head
    first."""
    record = engine.read_json(data.out / DISCOUNTS_FILE)
    rows = [[env, agent, *("/".join(f"{g:.4f}" for g in heads) for heads in per_eval)]
            for env, entry in record.items() for agent, per_eval in entry["agents"].items()]
    if not rows:
        return []
    count = len(rows[0]) - 2
    return ["H5's and H6's discounts at each evaluation's step (each head's, long first): "
            "`dqn-growing`'s grows from 0.9, 1 − γ times 0.98 every `gamma_every` steps "
            "(⌊budget / (2 · 114)⌋), up to 0.99 at half of the budget.", "",
            *table(["environment", "agent", *(f"eval {i + 1}" for i in range(count))], rows)]


def commits_sentence(data: StudyData) -> str:
    """The commits the cells were trained at (each run's config.json), with their counts."""
    commits = [r.meta.get("git_commit") for r in data.runs.values()]
    counts = {c: commits.count(c) for c in dict.fromkeys(commits)}
    return ("The cells were trained at commit " + ", ".join(
        f"{c} ({n} cell{'s' * (n != 1)})" for c, n in counts.items()) + ".")


def build_study3_report(data: StudyData, rows: list[TestRow]) -> str:
    quick = bool(data.manifest.get("quick"))
    first = ("**This is a quick study: its verdicts mean nothing; it checks that the pipeline "
             "runs.**" if quick else "# Does a short horizon help a stronger learner? Study 3")
    figures = ([f"![differences]({FIGURES_DIR}/differences.png)", ""] if rows else [])
    exploratory = exploratory_section(data, rows)
    lines = [first, "", *answer_section(data, rows), *figures, *tests_section(data, rows),
             *secondary_section(data),
             *(exploratory or ["## Exploratory (no tests, no verdicts)", ""]),
             *discount_section(data), *admission_section(data), *reuse_section(data),
             "For PPO's agents, `differs` compares the action taken with the long policy's own "
             "draw, and Q is the long critic's value V.", "", *per_env_section(data),
             f"![curves]({FIGURES_DIR}/per_env.png)", "", *powered_provenance_section(data),
             commits_sentence(data), ""]
    return "\n".join(lines) + "\n"


def write_study3_report(out: Path) -> Path:
    """report.md and figures/ of study 3 in `out`, from its files alone."""
    return write_staged_report(out, build_study3_report)
