"""`npvdqn study --suite powered`: the second, powered study of results/study2/PLAN.md.

    npvdqn study --suite powered --out results/study2          # every stage, resumable
    npvdqn study --suite powered --out /tmp/s2 --quick         # the pipeline in minutes
    npvdqn study --suite powered --out results/study2 --address auto   # on a Ray cluster

The stages run in order, each as Ray tasks of one run folder (`study.run_cells`), each folder
skipped once finished, so the same command goes on where it stopped:

1. random scores (`normalisation.json`), as the core study;
2. tuning: DQN with the start configuration on the tuning seeds (`tuning/<env>/start`); where
   it fails the admission rule by learning too early (auc), shorter budgets
   (`tuning/<env>/steps-<N>`); where it fails by its final score, the grid's points
   (`tuning/<env>/grid-<i>`); the chosen settings and the admitted environments in
   `tuning.json`;
3. pilot: `npv` on the pilot seeds with those settings (`pilot/<env>/npv`); the controls'
   rates in `pilot.json`;
4. power: the number of seeds from the pilot's and the tuning's variances (`power.json`);
5. the cells: every agent on every environment (`runs/<env>/<agent>`), N seeds where the
   environment is admitted, 10 where it is not;
6. the report (`npvdqn.analysis.powered`).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from npvdqn.analysis import powered as analysis
from npvdqn.analysis import stats
from npvdqn.analysis.scores import METRICS, seed_scores
from npvdqn.config import ConfigError
from npvdqn.errors import RunFolderError
from npvdqn.experiments.presets import (
    ADMIT_AUC,
    ADMIT_FINAL,
    BUDGETS,
    EXPLORATORY_SEEDS,
    GRID,
    PILOT_FILE,
    POWER_FILE,
    POWERED_AGENTS,
    POWERED_PILOT_SEED,
    POWERED_PILOT_SEEDS,
    POWERED_QUICK_ENVS,
    QUICK_SMOKE,
    SEEDS_MAX,
    SEEDS_MIN,
    SUITES,
    TUNING_FILE,
    TUNING_SEED,
    TUNING_SEEDS,
    SuiteEnv,
    powered_config,
)
from npvdqn.io.folders import read_run, write_json
from npvdqn.jobs.study import (
    Cell,
    greedy_share,
    measure_random,
    read_stage,
    run_stage,
    staged_study,
)
from npvdqn.util.lock import holds_folder

TUNING, PILOT = "tuning", "pilot"
MARGIN = analysis.MARGIN  # the equivalence margin δ, also the target minimum detectable D
FIRST_HOLM_ALPHA = stats.ALPHA / 10
"""The power analysis's level: Holm's first step over the ten difference tests."""
QUICK_SEEDS = QUICK_SMOKE["seeds"]


def suite(quick: bool) -> list[SuiteEnv]:
    return [e for e in SUITES["powered"] if not quick or e.name in POWERED_QUICK_ENVS]


def mean_scores(cell: Cell, out: Path, normalisation: dict) -> dict:
    """The cell's mean normalised final and auc over its seeds."""
    scores = seed_scores(read_run(cell.path(out)), cell.env, normalisation)
    return {metric: float(np.mean(values)) for metric, values in scores.items()}


def admitted(means: dict) -> bool:
    """The admission rule: a mean normalised final >= 0.5 and an auc <= 0.9."""
    return means["final"] >= ADMIT_FINAL and means["auc"] <= ADMIT_AUC


def chosen_point(entry: dict) -> tuple[str, dict, dict]:
    """(name, settings, means) of the tried point chosen by the plan's rules: the start
    configuration if it is admitted; else the largest admitted shorter budget; else the grid's
    best point by final score (ties: auc, then order) if it is admitted; else the start."""
    if admitted(entry["start"]):
        return "start", {}, entry["start"]
    for trial in entry["budgets"]:  # largest first
        if admitted(trial):
            return trial["point"], trial["settings"], trial
    if entry["grid"]:
        best = max(entry["grid"], key=lambda g: (g["final"], g["auc"]))  # first on ties
        if admitted(best):
            return best["point"], best["settings"], best
    return "start", {}, entry["start"]


def tune(envs: list[SuiteEnv], out: Path, normalisation: dict, record: dict, *,
         quick: bool) -> dict:
    """Stage 2: the start configuration on the tuning seeds; where it fails the admission rule
    by its auc alone, shorter budgets; where it fails by its final score, the grid;
    tuning.json."""
    seeds = QUICK_SEEDS if quick else TUNING_SEEDS
    grid = GRID[:2] if quick else GRID

    def cell(env: SuiteEnv, name: str, settings: dict) -> Cell:
        return Cell(env, name, powered_config(env, "dqn", settings, seed=TUNING_SEED,
                                              seeds=seeds, quick=quick), TUNING)

    start = {e.name: cell(e, "start", {}) for e in envs}
    run_stage(list(start.values()), out, record)
    first = {e.name: mean_scores(start[e.name], out, normalisation) for e in envs}
    trials: dict[str, list[tuple[Cell, dict]]] = {}
    for env in envs:
        if admitted(first[env.name]):
            continue
        if first[env.name]["final"] >= ADMIT_FINAL:  # too early: shorter budgets
            shorter = [b for b in BUDGETS if b < env.steps][::-1][:1 if quick else None]
            points = [(f"steps-{b}", {"steps": b}) for b in shorter]
        else:
            points = [(f"grid-{i}", p) for i, p in enumerate(grid)]
        trials[env.name] = [(cell(env, name, p), p) for name, p in points]
    run_stage([c for tried in trials.values() for c, _ in tried], out, record)
    table = {}
    for env in envs:
        entry = {"start": first[env.name], "budgets": [], "grid": []}
        for trial, settings in trials.get(env.name, []):
            kind = "budgets" if "steps" in settings else "grid"
            entry[kind].append({"point": trial.agent, "settings": settings,
                                **mean_scores(trial, out, normalisation)})
        chosen, settings, means = chosen_point(entry)
        entry.update(chosen=chosen, settings=settings, admitted=admitted(means),
                     final=means["final"], auc=means["auc"])
        table[env.name] = entry
        print(f"tuning: {env.name}: {chosen}, DQN final {means['final']:.3f}, auc "
              f"{means['auc']:.3f}: {'admitted' if entry['admitted'] else 'not admitted'}",
              flush=True)
    write_json(Path(out) / TUNING_FILE, table)
    return table


def pilot(envs: list[SuiteEnv], out: Path, tuning: dict, normalisation: dict, record: dict, *,
          quick: bool) -> dict:
    """Stage 3: npv on the pilot seeds; the controls' rates per environment, pilot.json."""
    seeds = QUICK_SEEDS if quick else POWERED_PILOT_SEEDS
    cells = [Cell(e, "npv", powered_config(e, "npv", tuning[e.name]["settings"],
                                           seed=POWERED_PILOT_SEED, seeds=seeds, quick=quick),
                  PILOT) for e in envs]
    run_stage(cells, out, record)
    table = {}
    for cell in cells:
        summary = read_run(cell.path(out)).summary
        greedy = greedy_share(cell.config)
        table[cell.env.name] = {
            "short_frac": summary["short_frac"], "short_differ_frac": summary["short_differ_frac"],
            "greedy_share": greedy,
            "p_mix": round(summary["short_frac"] / greedy, 3),
            "p_perturb": round(summary["short_differ_frac"] / greedy, 3),
            **mean_scores(cell, out, normalisation)}
        print(f"pilot: {cell.env.name}: p_mix {table[cell.env.name]['p_mix']}, p_perturb "
              f"{table[cell.env.name]['p_perturb']}", flush=True)
    write_json(Path(out) / PILOT_FILE, table)
    return table


def power(envs: list[SuiteEnv], out: Path, tuning: dict, normalisation: dict, *,
          quick: bool) -> dict:
    """Stage 4: σ²(e) per metric from DQN's tuning runs (the chosen settings) and npv's pilot,
    N from the plan's rule; power.json."""
    confirmatory = [e for e in envs if tuning[e.name]["admitted"]]
    variances: dict[str, dict] = {}
    for env in confirmatory:
        dqn_run = read_run(Path(out) / TUNING / env.name / tuning[env.name]["chosen"])
        npv_run = read_run(Path(out) / PILOT / env.name / "npv")
        dqn, npv = (seed_scores(r, env, normalisation) for r in (dqn_run, npv_run))
        variances[env.name] = {m: float(np.mean([np.var(dqn[m], ddof=1),
                                                 np.var(npv[m], ddof=1)]))
                               for m in METRICS}
    seeds, mde = SEEDS_MAX, {}
    if confirmatory:
        needed = [stats.seeds_for([v[m] for v in variances.values()], MARGIN,
                                  alpha=FIRST_HOLM_ALPHA, low=SEEDS_MIN, high=SEEDS_MAX)
                  for m in METRICS]
        seeds = max(needed)
    used = QUICK_SEEDS if quick else seeds
    for metric in METRICS:
        values = [v[metric] for v in variances.values()]
        mde[metric] = (stats.minimum_detectable_difference(values, used, alpha=FIRST_HOLM_ALPHA)
                       if values else float("nan"))
    result = {"confirmatory": [e.name for e in confirmatory], "variances": variances,
              "seeds_rule": seeds, "seeds": used, "capped": bool(confirmatory) and (
                  max(mde.values()) > MARGIN), "mde": mde, "target": MARGIN,
              "alpha": FIRST_HOLM_ALPHA, "power": 0.8, "quick": quick}
    print(f"power: {len(confirmatory)} confirmatory environments, {used} seeds per cell, "
          f"MDE final {mde['final']:.3f}, auc {mde['auc']:.3f}", flush=True)
    write_json(Path(out) / POWER_FILE, result)
    return result


def study_cells(envs: list[SuiteEnv], tuning: dict, rates: dict, seeds: int, *,
                quick: bool) -> list[Cell]:
    cells = []
    for env in envs:
        count = seeds if tuning[env.name]["admitted"] else (
            QUICK_SEEDS if quick else EXPLORATORY_SEEDS)
        cells += [Cell(env, agent, powered_config(env, agent, tuning[env.name]["settings"],
                                                  seed=0, seeds=count, rates=rates[env.name],
                                                  quick=quick))
                  for agent in POWERED_AGENTS]
    return sorted(cells, key=lambda c: -c.work)


def expected_cells(out: Path, manifest: dict) -> list[Cell]:
    """The cells of the finished second study in `out`, with the configs its stages' records
    (tuning.json, pilot.json, power.json) give them: those `powered_study` trains last."""
    quick = bool(manifest.get("quick"))
    tuning, rates, power = (read_stage(out, name) for name in (TUNING_FILE, PILOT_FILE,
                                                               POWER_FILE))
    try:
        return study_cells(suite(quick), tuning, rates, power["seeds"], quick=quick)
    except (KeyError, TypeError, ConfigError):
        raise RunFolderError(f"invalid out={str(out)!r}: its {TUNING_FILE}, {PILOT_FILE} and "
                             f"{POWER_FILE} do not give every environment's settings; run the "
                             "study again") from None


def _stages(envs: list[SuiteEnv], quick: bool, out: Path, record: dict) -> list[Cell]:
    """The stages before the cells (1–4); the cells."""
    probes = [Cell(e, "dqn", powered_config(e, "dqn", {}, seed=0, seeds=1, quick=quick))
              for e in envs]
    normalisation = measure_random(probes, out)
    tuning = tune(envs, out, normalisation, record, quick=quick)
    rates = pilot(envs, out, tuning, normalisation, record, quick=quick)
    seeds = power(envs, out, tuning, normalisation, quick=quick)["seeds"]
    return study_cells(envs, tuning, rates, seeds, quick=quick)


@holds_folder("out")  # one process per folder (npvdqn.util.lock)
def powered_study(out: Path, *, quick: bool = False, address: str | None = None,
                  overwrite: bool = False,
                  before_cells: bool = False, hours: float | None = None) -> Path:
    """Every stage of the second study in `out` (see the module's docstring)."""
    envs = suite(quick)
    return staged_study(out, {"suite": "powered", "quick": quick, "pilot": False},
                        f"powered suite, {len(envs)} candidate environments",
                        partial(_stages, envs, quick), analysis.write_powered_report,
                        address=address, overwrite=overwrite,
                        before_cells=before_cells, hours=hours)
