"""`npvdqn study --suite study3`: study 3 of results/study3/PLAN.md, a short horizon in DQN,
Rainbow and PPO.

    npvdqn study --suite study3 --out results/study3          # every stage, resumable
    npvdqn study --suite study3 --out /tmp/s3 --quick         # the pipeline in minutes
    npvdqn study --suite study3 --out results/study3 --address auto   # on a Ray cluster

The stages run in order, each as Ray tasks of one run folder (`study.run_cells`), each folder
skipped once finished, so the same command goes on where it stopped (`study.staged_study`):

1. the normalisation: the powered study's (results/study2/normalisation.json), copied;
2. tuning: DQN's settings and admission are the powered study's (results/study2/tuning.json,
   not tuned again); Rainbow and PPO train their start configuration on the tuning seeds
   (`tuning/<env>/<learner>-start`), and where it fails the admission rule by its final score
   only, the learner's 4-point grid (`tuning/<env>/<learner>-grid-<i>`); the chosen settings
   and each learner's admission per environment in `tuning.json`;
3. pilot: each learner's pilot agent (`presets.STUDY3_PILOT_AGENTS`) on the pilot seeds where
   its learner is admitted (`pilot/<env>/<agent>`, `pilot.json`);
4. power: the number of seeds N from the plan's variances (`power.json`); the DQN agents'
   discounts at each evaluation (`discounts.json`);
5. the cells: every agent on every environment (`runs/<env>/<agent>`), N seeds where its
   learner is admitted, 10 where it is not; then whether the `dqn` and `npv` cells equal the
   powered study's committed cells byte for byte (`reuse.json`);
6. the report (`npvdqn.analysis.study3`).
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np

from npvdqn.analysis import stats
from npvdqn.analysis import study3 as analysis
from npvdqn.analysis.powered import pairs
from npvdqn.analysis.scores import METRICS, seed_scores
from npvdqn.config import ConfigError
from npvdqn.core.schedules import make_discounts
from npvdqn.errors import RunFolderError
from npvdqn.experiments.presets import (
    ADMIT_AUC,
    ADMIT_FINAL,
    DISCOUNTS_FILE,
    EXPLORATORY_SEEDS,
    NORMALISATION,
    PILOT_FILE,
    POWER_FILE,
    POWERED_RESULTS,
    QUICK_SMOKE,
    REUSE_FILE,
    REUSED_AGENTS,
    STUDY3_GRIDS,
    STUDY3_LEARNERS,
    STUDY3_PILOT_AGENTS,
    STUDY3_PILOT_SEED,
    STUDY3_QUICK_ENVS,
    STUDY3_SPEC,
    STUDY3_TUNING_SEED,
    STUDY3_TUNING_SEEDS,
    SUITES,
    TUNING_FILE,
    SuiteEnv,
    study3_config,
)
from npvdqn.io.folders import read_config, read_run, write_json
from npvdqn.io.tables import CSV_FILES
from npvdqn.jobs.powered import admitted, chosen_point, mean_scores
from npvdqn.jobs.study import RUNS_DIR, Cell, read_stage, run_stage, staged_study
from npvdqn.util.lock import holds_folder

TUNING, PILOT = "tuning", "pilot"
TUNED = tuple(STUDY3_GRIDS)
"""The learners tuned here (Rainbow, PPO); DQN's settings are the powered study's."""
MARGIN = STUDY3_SPEC.delta
"""The equivalence margin δ, also the largest minimum detectable D the power rule allows."""
FIRST_HOLM_ALPHA = stats.ALPHA / sum(h.test == "difference" for h in STUDY3_SPEC.hypotheses)
"""The power rule's level: Holm's first step over the twelve difference tests (0.00417)."""
QUICK_SEEDS = QUICK_SMOKE["seeds"]


def suite(quick: bool) -> list[SuiteEnv]:
    return [e for e in SUITES["study3"] if not quick or e.name in STUDY3_QUICK_ENVS]


def powered_record(name: str) -> dict:
    """One of the powered study's records (tuning.json, normalisation.json); RunFolderError
    (one line) where this checkout lacks it."""
    path = POWERED_RESULTS / name
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        raise RunFolderError(f"study 3 takes DQN's settings and the normalisation from the "
                             f"powered study's {name}, which is missing or damaged at {path}; "
                             "run it from a checkout of the repository") from None


def normalise_as_powered(envs: list[SuiteEnv], out: Path) -> dict:
    """Stage 1: the powered study's random and reference scores of the environments, copied
    into OUT/normalisation.json (the plan: its normalisation, not measured again)."""
    powered = powered_record(NORMALISATION)
    table = {e.name: {**powered[e.name], "source": f"results/study2/{NORMALISATION}"}
             for e in envs}
    write_json(Path(out) / NORMALISATION, table)
    return table


def settings_of(entry: dict) -> dict[str, dict]:
    """One environment's tuning.json entry as `presets.study3_config` takes it: each
    learner's chosen settings."""
    return {learner: choice["settings"] for learner, choice in entry.items()}


def frozen_dqn(envs: list[SuiteEnv]) -> dict:
    """DQN's entry per environment: the powered study's chosen settings, means and admission
    (its tuning seeds 1000–1004), not tuned again."""
    powered = powered_record(TUNING_FILE)
    return {e.name: {"source": f"results/study2/{TUNING_FILE}",
                     **{k: powered[e.name][k] for k in ("chosen", "settings", "admitted",
                                                        "final", "auc")}}
            for e in envs}


def fails_by_final_only(means: dict) -> bool:
    """Where the plan tries a learner's grid: its final score fails the rule, its auc passes.
    (A start that fails by both is not tried further: the plan gives the grid to a failure
    "by its final score only" and admits no learner whose auc fails.)"""
    return means["final"] < ADMIT_FINAL and means["auc"] <= ADMIT_AUC


def tuning_cell(env: SuiteEnv, learner: str, point: str, settings: dict, dqn: dict, *,
                quick: bool) -> Cell:
    """A tuned learner's run on the tuning seeds at one point (`start`, `grid-<i>`), over the
    powered study's DQN settings there (`dqn`, which Rainbow keeps beside its preset)."""
    chosen = {"dqn": dqn, "rainbow": {}, "ppo": {}, learner: settings}
    seeds = QUICK_SEEDS if quick else STUDY3_TUNING_SEEDS
    return Cell(env, f"{learner}-{point}", study3_config(
        env, learner, chosen, seed=STUDY3_TUNING_SEED, seeds=seeds, quick=quick), TUNING)


def grid_trials(start: Cell, learner: str, dqn: dict, *, quick: bool
                ) -> tuple[list[tuple[str, dict, Cell]], list[dict]]:
    """A learner's grid on one environment: the points tried, (point, settings, cell), and
    those not tried, with why. A point whose run is the start's keeps the start's cell (it is
    not trained again); a point that is no valid Config there (PPO's 16 environments per seed
    where a tenth of the budget is not a multiple of 16: the plan's evaluation every tenth
    stands) is not tried. A quick study tries the grid's first two points."""
    tried, not_tried = [], []
    for index, settings in enumerate(STUDY3_GRIDS[learner][:2 if quick else None]):
        point = f"grid-{index}"
        try:
            trial = tuning_cell(start.env, learner, point, settings, dqn, quick=quick)
        except ConfigError as error:
            not_tried.append({"point": point, "settings": settings, "why": str(error)})
            continue
        tried.append((point, settings, start if trial.config == start.config else trial))
    return tried, not_tried


def tune(envs: list[SuiteEnv], out: Path, normalisation: dict, record: dict, *,
         quick: bool) -> dict:
    """Stage 2: Rainbow's and PPO's start on the tuning seeds, their grid where the start
    fails by its final score only, the point chosen by `powered.chosen_point` (the start if
    admitted, else the grid's best final, ties by auc then order, if admitted); DQN's entry
    the powered study's. tuning.json, per environment and learner."""
    dqn = frozen_dqn(envs)
    start = {(e.name, learner): tuning_cell(e, learner, "start", {}, dqn[e.name]["settings"],
                                            quick=quick)
             for e in envs for learner in TUNED}
    run_stage(list(start.values()), out, record, TUNING)
    first = {key: mean_scores(c, out, normalisation) for key, c in start.items()}
    grids = {(name, learner): grid_trials(start[name, learner], learner,
                                          dqn[name]["settings"], quick=quick)
             for (name, learner), means in first.items() if fails_by_final_only(means)}
    run_stage([c for key, (tried, _) in grids.items() for *_, c in tried if c is not start[key]],
              out, record, TUNING)
    table = {e.name: {"dqn": dqn[e.name]} for e in envs}
    for (name, learner), start_cell in start.items():
        tried, not_tried = grids.get((name, learner), ([], []))
        runs = {"start": start_cell, **{point: c for point, _, c in tried}}
        grid = [{"point": point, "settings": settings, "run": _relative(c, out),
                 **mean_scores(c, out, normalisation)} for point, settings, c in tried]
        chosen, settings, means = chosen_point({"start": first[name, learner], "budgets": [],
                                                "grid": grid})
        table[name][learner] = {
            "start": first[name, learner], "grid": grid, "not_tried": not_tried,
            "chosen": chosen, "settings": settings, "admitted": admitted(means),
            "final": means["final"], "auc": means["auc"], "run": _relative(runs[chosen], out)}
    for name, entry in table.items():
        print(f"tuning: {name}: " + "; ".join(
            f"{learner} {choice['chosen']}, final {choice['final']:.3f}, auc "
            f"{choice['auc']:.3f}: {'admitted' if choice['admitted'] else 'not admitted'}"
            for learner, choice in entry.items()), flush=True)
    write_json(Path(out) / TUNING_FILE, table)
    return table


def _relative(cell: Cell, out: Path) -> str:
    return str(cell.path(out).relative_to(out))


def pilot(envs: list[SuiteEnv], out: Path, tuning: dict, normalisation: dict, record: dict, *,
          quick: bool) -> dict:
    """Stage 3: each learner's pilot agent on the pilot seeds where the learner is admitted;
    its means and acting rates in pilot.json."""
    seeds = QUICK_SEEDS if quick else STUDY3_SPEC.seeds.pilot
    cells = [Cell(e, agent, study3_config(e, agent, settings_of(tuning[e.name]),
                                          seed=STUDY3_PILOT_SEED, seeds=seeds, quick=quick),
                  PILOT)
             for e in envs for learner, agent in STUDY3_PILOT_AGENTS.items()
             if tuning[e.name][learner]["admitted"]]
    run_stage(cells, out, record, PILOT)
    table: dict[str, dict] = {}
    for c in cells:
        summary = read_run(c.path(out)).summary
        table.setdefault(c.env.name, {})[c.agent] = {
            "short_frac": summary["short_frac"], "short_differ_frac": summary["short_differ_frac"],
            **mean_scores(c, out, normalisation)}
    for name, agents in table.items():
        print(f"pilot: {name}: " + "; ".join(f"{agent} final {v['final']:.3f}" for agent, v in
                                             agents.items()), flush=True)
    write_json(Path(out) / PILOT_FILE, table)
    return table


def baseline_run(agent: str, env: SuiteEnv, out: Path, tuning: dict) -> Path:
    """The run whose seeds give a hypothesis's baseline variance: Rainbow's and PPO's chosen
    tuning run; DQN's, the powered study's chosen tuning run (seeds 1000–1004); npv's, the
    powered study's pilot (2000–2004)."""
    if agent == "npv":
        return POWERED_RESULTS / PILOT / env.name / "npv"
    if agent == "dqn":
        return POWERED_RESULTS / TUNING / env.name / tuning[env.name]["dqn"]["chosen"]
    return Path(out) / tuning[env.name][agent]["run"]


def baseline_agent(x: str, y: str) -> str:
    """The agent whose tuning-seed runs give the first variance: y, the learner's baseline;
    x where y is the pilot agent itself (H6: npv against dqn-growing)."""
    return x if y in STUDY3_PILOT_AGENTS.values() else y


def power(envs: list[SuiteEnv], out: Path, tuning: dict, normalisation: dict, *,
          quick: bool) -> dict:
    """Stage 4: per hypothesis, environment (its learner's admitted ones) and metric, σ²(e) =
    the mean of the baseline's variance over its tuning seeds (`baseline_run`) and the pilot
    agent's over the pilot seeds (unbiased); N = the smallest N in [min, max] with MDE_h(N) =
    (z_{1−α/2} + z_{0.8})·√(Σₑ 2σ²(e) / N) / E_h <= δ for every hypothesis and metric, α Holm's
    first level over the twelve difference tests (3.71 · SE_h(N)); power.json."""
    low, high = STUDY3_SPEC.seeds.low, STUDY3_SPEC.seeds.high
    hypotheses = {}
    for key, x, y in pairs(STUDY3_SPEC):
        learner = STUDY3_LEARNERS[x]
        pilot_agent, base = STUDY3_PILOT_AGENTS[learner], baseline_agent(x, y)
        variances = {}
        for env in (e for e in envs if tuning[e.name][learner]["admitted"]):
            runs = (baseline_run(base, env, out, tuning), Path(out) / PILOT / env.name /
                    pilot_agent)
            per_run = [seed_scores(read_run(run), env, normalisation) for run in runs]
            variances[env.name] = {m: float(np.mean([np.var(s[m], ddof=1) for s in per_run]))
                                   for m in METRICS}
        hypotheses[key] = {"x": x, "y": y, "baseline": base, "pilot": pilot_agent,
                           "variances": variances}
    needed = [stats.seeds_for([v[m] for v in h["variances"].values()], MARGIN,
                              alpha=FIRST_HOLM_ALPHA, low=low, high=high)
              for h in hypotheses.values() if h["variances"] for m in METRICS]
    seeds = max(needed, default=high)
    used = QUICK_SEEDS if quick else seeds
    for h in hypotheses.values():
        h["mde"] = {m: stats.minimum_detectable_difference(
            [v[m] for v in h["variances"].values()], used, alpha=FIRST_HOLM_ALPHA)
            if h["variances"] else None for m in METRICS}
    worst = max((v for h in hypotheses.values() for v in h["mde"].values() if v is not None),
                default=0.0)
    capped = any(stats.minimum_detectable_difference([v[m] for v in h["variances"].values()],
                                                     high, alpha=FIRST_HOLM_ALPHA) > MARGIN
                 for h in hypotheses.values() if h["variances"] for m in METRICS)
    result = {"hypotheses": hypotheses, "seeds_rule": seeds, "seeds": used, "capped": capped,
              "target": MARGIN, "alpha": FIRST_HOLM_ALPHA, "power": 0.8, "min": low,
              "max": high, "quick": quick}
    print(f"power: {used} seeds per cell (the rule's {seeds}), the largest MDE {worst:.3f}",
          flush=True)
    write_json(Path(out) / POWER_FILE, result)
    return result


def study_cells(envs: list[SuiteEnv], tuning: dict, seeds: int, *, quick: bool) -> list[Cell]:
    """Every agent on every environment, seeds 0 … N−1 where its learner is admitted there,
    10 where not (2 in a quick study), longest first."""
    cells = []
    for env in envs:
        settings = settings_of(tuning[env.name])
        for agent, learner in STUDY3_LEARNERS.items():
            count = seeds if tuning[env.name][learner]["admitted"] else (
                QUICK_SEEDS if quick else EXPLORATORY_SEEDS)
            cells.append(Cell(env, agent, study3_config(env, agent, settings, seed=0,
                                                        seeds=count, quick=quick)))
    return sorted(cells, key=lambda c: -c.work)


def record_discounts(cells: list[Cell], out: Path) -> dict:
    """Each DQN agent's discounts (long head first) at each evaluation's step, the growing one
    included, per environment (discounts.json, for the report's H5 and H6): what the last
    gradient step before the evaluation learnt with."""
    table: dict[str, dict] = {}
    for cell in (c for c in cells if STUDY3_LEARNERS[c.agent] == "dqn"):
        config = cell.config
        steps = range(config.eval_every, config.steps + 1, config.eval_every)
        discounts = make_discounts(config)
        entry = table.setdefault(cell.env.name, {"steps": list(steps), "agents": {}})
        entry["agents"][cell.agent] = [[float(g) for g in np.asarray(discounts(step - 1))]
                                       for step in steps]
    write_json(Path(out) / DISCOUNTS_FILE, table)
    return table


def compare_with_powered(envs: list[SuiteEnv], out: Path) -> dict:
    """After the cells: whether each `dqn` and `npv` cell's CSVs are the powered study's
    committed cell's bytes (reuse.json). The plan re-uses those cells only where this study's
    code reproduces them bit for bit; this study trains both agents like every other and
    records here, per environment, whether they came out the same."""
    table: dict[str, dict] = {}
    for env in envs:
        for agent in REUSED_AGENTS:
            trained = Path(out) / RUNS_DIR / env.name / agent
            committed = POWERED_RESULTS / RUNS_DIR / env.name / agent
            differing = [name for name in CSV_FILES if not (committed / name).is_file()
                         or (trained / name).read_bytes() != (committed / name).read_bytes()]
            table.setdefault(env.name, {})[agent] = {
                "committed": f"results/study2/runs/{env.name}/{agent}",
                "identical": not differing, "differing": differing,
                "seeds": read_config(trained).seeds,
                "committed_seeds": read_config(committed).seeds}
    write_json(Path(out) / REUSE_FILE, table)
    same = sum(v["identical"] for agents in table.values() for v in agents.values())
    print(f"study: {same} of {2 * len(envs)} dqn and npv cells equal the powered study's "
          "bytes", flush=True)
    return table


def expected_cells(out: Path, manifest: dict) -> list[Cell]:
    """The cells of the finished study 3 in `out`, with the configs its stages' records
    (tuning.json, power.json) give them: those `study3_study` trains last."""
    quick = bool(manifest.get("quick"))
    tuning, power_record = read_stage(out, TUNING_FILE), read_stage(out, POWER_FILE)
    try:
        return study_cells(suite(quick), tuning, power_record["seeds"], quick=quick)
    except (KeyError, TypeError, ConfigError):
        raise RunFolderError(f"invalid out={str(out)!r}: its {TUNING_FILE} and {POWER_FILE} do "
                             "not give every environment's settings; run the study "
                             "again") from None


def _stages(envs: list[SuiteEnv], quick: bool, out: Path, record: dict) -> list[Cell]:
    """The stages before the cells (1–4); the cells."""
    normalisation = normalise_as_powered(envs, out)
    tuning = tune(envs, out, normalisation, record, quick=quick)
    pilot(envs, out, tuning, normalisation, record, quick=quick)
    seeds = power(envs, out, tuning, normalisation, quick=quick)["seeds"]
    cells = study_cells(envs, tuning, seeds, quick=quick)
    record_discounts(cells, out)
    return cells


@holds_folder("out")  # one process per folder (npvdqn.util.lock)
def study3_study(out: Path, *, quick: bool = False, address: str | None = None,
                 overwrite: bool = False,
                 before_cells: bool = False, hours: float | None = None) -> Path:
    """Every stage of study 3 in `out` (see the module's docstring)."""
    envs = suite(quick)
    for name in (TUNING_FILE, NORMALISATION):  # one line, before anything is written
        powered_record(name)
    return staged_study(out, {"suite": "study3", "quick": quick, "pilot": False},
                        f"study 3, {len(envs)} environments × {len(STUDY3_LEARNERS)} agents",
                        partial(_stages, envs, quick), analysis.write_study3_report,
                        address=address, overwrite=overwrite,
                        before_cells=before_cells, hours=hours,
                        after_cells=partial(compare_with_powered, envs))
