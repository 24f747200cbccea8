"""`npvdqn study`: every agent of `presets.AGENTS` on every environment of a suite, 10 seeds.

    npvdqn study --out results/study                    # the core suite on this machine
    npvdqn study --out /tmp/study --quick               # the pipeline in a few minutes
    npvdqn study --suite minatar --address auto         # on a Ray cluster
    npvdqn study --pilot --out results/study/pilot      # the pilot that set mix's rates
    npvdqn report --out results/study                   # report.md and figures again

Each (environment, agent) cell is one `npvdqn train` run folder, `OUT/runs/<env>/<agent>/`,
its seeds batched in one compiled program; cells are Ray tasks of one CPU each, spread over
this machine's cores (a local Ray, started and stopped here) or over a cluster (`--address`;
every node needs npvdqn installed and OUT on a shared file system). A finished cell is
skipped, so an interrupted study goes on where it stopped when run again. Before any cell
trains, each environment's random-policy score is measured (`OUT/normalisation.json`).
`OUT/study.json` records the suite, the agents, the cells' times and the provenance; the
report (`npvdqn.analysis.study`) reads only these files. The hypotheses it tests are those of
`results/study/PLAN.md`, committed before the study's results.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from npvdqn.config import Config, ConfigError
from npvdqn.errors import Interrupted, RunFolderError
from npvdqn.experiments.presets import (
    AGENTS,
    NORMALISATION,
    PILOT_SEED,
    PILOT_SEEDS,
    QUICK_ENVS,
    RANDOM_EPISODES,
    STUDY_MANIFEST,
    SUITES,
    TUNING_FILE,
    SuiteEnv,
    study_config,
)
from npvdqn.experiments.spec import (
    SPEC_FILE,
    SPEC_TUNING_SEED,
    STAGED_SUITES,
    EnvSpec,
    StudySpec,
    load_spec,
    parse_spec,
    staged_suite_of,
)
from npvdqn.io.folders import (
    config_changes,
    holds_this_run,
    is_complete,
    read_config,
    read_run,
    write_json,
)
from npvdqn.io.provenance import provenance
from npvdqn.util.cluster import reach
from npvdqn.util.lock import holds_folder

CELL_RETRIES = 3  # Ray task retries of a cell whose worker process or node died
TIME_MARGIN = 1.25
"""Under a time budget (--hours) a cell starts only where 1.25 × its estimated seconds fit the
time left: the estimate scales another run's seconds per seed-step, which is not exact."""
RUNS_DIR = "runs"
Suite = Literal["core", "minatar", "powered", "study3"]


@dataclass(frozen=True)
class Cell:
    """One (environment, agent) pair of the study: one run folder."""

    env: SuiteEnv
    agent: str
    config: Config
    stage: str = RUNS_DIR
    """The folder of OUT it lives in: `runs` (the study's cells), or a stage before them
    (`tuning`, `pilot`) of the second study."""

    @property
    def label(self) -> str:
        prefix = "" if self.stage == RUNS_DIR else f"{self.stage}/"
        return f"{prefix}{self.env.name}/{self.agent}"

    def path(self, out: Path) -> Path:
        return Path(out) / self.stage / self.env.name / self.agent

    @property
    def work(self) -> int:
        """Its cost, roughly: seed-steps times heads (for the time-left estimate)."""
        return self.config.steps * self.config.seeds * (1 + self.config.num_horizons)


def plan(suite: str, agents: tuple[str, ...] = (), *, quick: bool = False,
         pilot: bool = False) -> list[Cell]:
    """The cells of a study, longest first; ConfigError for an unknown suite or agent."""
    if suite not in SUITES:
        raise ConfigError("suite", suite, f"allowed: {', '.join(SUITES)}")
    unknown = [a for a in agents if a not in AGENTS]
    if unknown:
        raise ConfigError("agents", unknown[0], f"allowed: {', '.join(AGENTS)}")
    if pilot and agents:
        raise ConfigError("agents", " ".join(agents), "the pilot runs the npv agent alone")
    chosen = ("npv",) if pilot else agents or tuple(AGENTS)
    envs = [e for e in SUITES[suite] if not quick or e.name in QUICK_ENVS or suite != "core"]
    if quick and suite != "core":
        envs = envs[:1]
    cells = [Cell(e, a, study_config(e, a, quick=quick, pilot=pilot))
             for e in envs for a in chosen]
    return sorted(cells, key=lambda c: -c.work)


# ---- the normalisation ----

def measure_random(cells: list[Cell], out: Path, episodes: int = RANDOM_EPISODES) -> dict:
    """Each environment's random-policy score (mean and standard error over `episodes`
    uniform-random episodes, seed 0) and best score, in OUT/normalisation.json; an entry
    already there for the same env and episodes is kept."""
    import jax
    import numpy as np

    from npvdqn.runners import env_for
    from npvdqn.runners.greedy import random_episodes

    path = Path(out) / NORMALISATION
    table = _read_normalisation(path) if path.is_file() else {}
    for cell in cells:
        entry = table.get(cell.env.name, {})
        if entry.get("env") == cell.config.env and entry.get("episodes") == episodes:
            continue
        env, params = env_for(cell.config)
        returns, lengths = random_episodes(env, params, jax.random.key(0), episodes)
        returns = cell.env.episode_scores(np.asarray(returns), np.asarray(lengths))
        best, best_source = best_score(cell)
        table[cell.env.name] = {
            "env": cell.config.env, "episodes": episodes,
            "random": float(returns.mean()),
            "random_se": float(returns.std(ddof=1) / np.sqrt(episodes)),
            "best": best, "best_source": best_source,
            "steps": cell.config.steps, "why": cell.env.why}
        print(f"study: random score of {cell.env.name}: {returns.mean():.3f} "
              f"(± {table[cell.env.name]['random_se']:.3f}, {episodes:,} episodes)", flush=True)
    write_json(path, table)
    return table


def best_score(cell: Cell) -> tuple[float, str]:
    """The environment's best score and its source; for a gridworld cut short (a quick study's
    100-step episodes) the best undiscounted return within that cut, since the suite's best is
    that of 1,000-step episodes."""
    config = cell.config
    if config.env == "gridworld" and config.grid_max_steps != Config.grid_max_steps:
        from npvdqn.envs.gridworld import optimal_return

        return float(optimal_return(config.grid_params)), (
            f"computed: the best return within {config.grid_max_steps}-step episodes "
            "(npvdqn.envs.gridworld.optimal_return)")
    return cell.env.best, cell.env.best_source


# ---- running the cells ----

def _train_cell(config: dict, path: str) -> float:
    """A Ray task: train one cell into its folder (seeds batched, one process); seconds."""
    from npvdqn.api import train
    from npvdqn.util.cache import enable_compilation_cache

    enable_compilation_cache()
    start = time.perf_counter()
    train(Config.from_dict(config), out=path, overwrite=True, workers=1)
    return time.perf_counter() - start


def is_finished(cell: Cell, out: Path, *, overwrite: bool = False) -> bool:
    """True if the cell's folder holds this very run (`folders.holds_this_run`)."""
    return holds_this_run(cell.path(out), cell.config, overwrite=overwrite,
                          whose="this study's cell", again=f"study: training {cell.label} again")


def progress(running, waiting: list[Cell], deadline: float | None, done_work: int,
             elapsed: float) -> str:
    """'N left, about T left' (T from the work done so far), 'N left, done' at the end; under a
    time budget 'R running, W waiting', and T counts the started cells only."""
    running = list(running)
    count = (f"{len(running)} running, {len(waiting)} waiting" if deadline
             else f"{len(running) + len(waiting)} left")
    if not running:
        return f"{count}, done" if not waiting else count
    left_work = sum(c.work for c in running) + (0 if deadline else sum(c.work for c in waiting))
    if done_work == 0:
        return f"{count}, time left unknown until a cell finishes"
    seconds = elapsed / done_work * left_work
    return count + (f", about {seconds / 60:.0f} min left" if seconds >= 90
                    else f", about {seconds:.0f} s left")


def start_ray(address: str | None, out: Path | None = None) -> None:
    """Ray for the cells, before this process imports JAX (Ray forks its daemons); Ray's own
    messages go to OUT/ray.log."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    from npvdqn.jobs.sweep import start_ray as start
    from npvdqn.runners import ONE_THREAD_XLA_FLAGS

    # One single-threaded XLA per task: the tasks share the cores.
    start(address, None, env_vars={"XLA_FLAGS": ONE_THREAD_XLA_FLAGS},
          log_file=Path(out) / "ray.log" if out is not None else None)


_DEADLINE: ContextVar[float | None] = ContextVar("deadline", default=None)
"""The `time.perf_counter()` by which this call's cells must be done (`time_budget`), or None."""


class BudgetSpent(Exception):  # noqa: N818 (not an error: the call did what it was asked)
    """The call's time budget (--hours) left cells waiting; the message says how many and
    that the same command goes on."""


@contextlib.contextmanager
def time_budget(hours: float | None):
    """Within it, `run_cells` starts a cell only while its estimate fits before `hours` from
    now (None: no budget); one line (ConfigError) for a budget that is not a positive number."""
    check_hours(hours)
    token = _DEADLINE.set(None if hours is None else time.perf_counter() + 3600 * hours)
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def check_hours(hours: float | None) -> None:
    """ConfigError (one line) for a time budget that is not a positive number of hours."""
    if hours is not None and (isinstance(hours, bool) or not isinstance(hours, int | float)
                              or not math.isfinite(hours) or hours <= 0):
        raise ConfigError("hours", hours, "a positive number of hours (the time this call may "
                                          "train for)")


def budget_spent(out: Path, manifest: dict, spent: BudgetSpent, start: float) -> Path:
    """The end of a call whose time budget left cells waiting: study.json written (no report,
    which needs every cell), the line that says so printed; returns OUT."""
    manifest["last_call"] = {"wall_seconds": time.perf_counter() - start, "stopped": str(spent)}
    write_json(Path(out) / STUDY_MANIFEST, manifest)
    print(spent, flush=True)
    return Path(out)


def learner_of(config: Config) -> tuple:
    """What a run's cost per seed-step depends on most: its environment, its kind of learner
    (PPO, PQN or one with a replay buffer) and the replay learner's Rainbow parts."""
    kind = config.algo if config.algo in ("ppo", "pqn") else "replay"
    return config.env, kind, config.distributional, config.noisy, config.per


def measured_rates(out: Path) -> dict[tuple, float]:
    """Seconds per seed-step (compile and run, from summary.json) of the slowest finished run
    of each `learner_of` in OUT's folders of runs (`runs/`, `tuning/`, `pilot/`): the slowest,
    so that a second head or another layout of the same learner is not underestimated."""
    rates: dict[tuple, float] = {}
    for summary in sorted(Path(out).glob("*/*/*/summary.json")):
        try:
            config = read_config(summary.parent)
            record = json.loads(summary.read_text())
            seconds = float(record["compile_seconds"]) + float(record["run_seconds"])
        except (RunFolderError, ConfigError, OSError, ValueError, KeyError, TypeError):
            continue  # a damaged folder estimates nothing (its cell is trained or refused)
        key = learner_of(config)
        rates[key] = max(rates.get(key, 0.0), seconds / (config.seeds * config.steps))
    return rates


def estimated_seconds(cell: Cell, rates: dict[tuple, float]) -> float | None:
    """The cell's seconds by `measured_rates`, scaled to its seeds and steps; None where OUT
    holds no finished run of its environment and learner."""
    rate = rates.get(learner_of(cell.config))
    return None if rate is None else rate * cell.config.seeds * cell.config.steps


def next_fitting(waiting: list[Cell], rates: dict[tuple, float], left: float) -> Cell | None:
    """The waiting cell with the largest estimate that fits `left` seconds with TIME_MARGIN,
    or None; one with no estimate never fits."""
    fitting = [(seconds, -i, cell) for i, cell in enumerate(waiting)
               if (seconds := estimated_seconds(cell, rates)) is not None
               and TIME_MARGIN * seconds <= left]
    return max(fitting, key=lambda f: f[:2])[2] if fitting else None


def _waiting_line(waiting: list[Cell], out: Path, total: int) -> str:
    rates = measured_rates(out)
    seconds = [estimated_seconds(c, rates) for c in waiting]
    known = [s for s in seconds if s is not None]
    unknown = len(seconds) - len(known)
    work = f" (about {sum(known) / 3600:.1f} core-hours by OUT's runs)" if known else ""
    why = f"; {unknown} have no estimate yet (no finished run of their environment and " \
          "learner in OUT: run one without --hours)" if unknown else ""
    return (f"study: the time budget (--hours) is spent: {len(waiting)} of {total} cells wait"
            f"{work}{why}; the same command goes on")


def run_cells(cells: list[Cell], out: Path, *, record: dict) -> list[str]:
    """Train the cells as Ray tasks (one CPU each) on the Ray that `start_ray` started,
    printing a line per finished cell with the cells done / left and the time left; returns
    the labels of failed cells. Under a `time_budget` the cells start one per free CPU, each
    the costliest that fits the time left (`next_fitting`), and BudgetSpent (after the
    started ones finish) says how many wait."""
    import ray

    failed: list[str] = []
    # A cell whose worker or node dies is trained again (it is deterministic and written
    # atomically); one that raises is not (retry_exceptions=False): it is reported FAILED.
    task = ray.remote(num_cpus=1, max_retries=CELL_RETRIES, retry_exceptions=False)(_train_cell)
    deadline, waiting, pending = _DEADLINE.get(), list(cells), {}
    slots = len(cells) if deadline is None else max(1, int(ray.cluster_resources().get("CPU", 1)))

    def start_more() -> None:
        while waiting and len(pending) < slots:
            if deadline is None:
                cell = waiting.pop(0)
            else:
                rates, left = measured_rates(out), deadline - time.perf_counter()
                cell = next_fitting(waiting, rates, left)
                if cell is None:
                    return
                waiting.remove(cell)
                print(f"study: starting {cell.label}, about "
                      f"{estimated_seconds(cell, rates) / 60:.0f} min by OUT's runs "
                      f"({left / 60:.0f} min of the budget left)", flush=True)
            pending[task.remote(cell.config.to_dict(), str(cell.path(out).resolve()))] = cell

    start_more()
    start, done_work = time.perf_counter(), 0
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        cell = pending.pop(ready[0])
        try:
            seconds = ray.get(ready[0])
            done_work += cell.work
            record[cell.label] = {"train_seconds": seconds}
            what = f"{cell.label} done in {seconds:.0f} s"
        except Exception as error:  # noqa: BLE001 (a cell's failure is reported, not fatal)
            failed.append(cell.label)
            what = f"{cell.label} FAILED: {str(error).strip().splitlines()[-1]}"
        start_more()
        state = progress(pending.values(), waiting, deadline, done_work,
                         time.perf_counter() - start)
        print(f"study: {len(cells) - len(pending) - len(waiting)}/{len(cells)} cells, {state} "
              f"({what})", flush=True)
    if waiting and not failed:
        raise BudgetSpent(_waiting_line(waiting, out, len(cells)))
    return failed


def run_stage(cells: list[Cell], out: Path, record: dict, stage: str = "") -> None:
    """Train the unfinished `cells` of a stage; a failure stops the study (RunFolderError
    naming the runs, which the same command trains again)."""
    todo = [c for c in cells if not is_finished(c, out)]
    failed = run_cells(todo, out, record=record) if todo else []
    if failed:
        raise RunFolderError(f"{len(failed)} {stage + ' ' if stage else ''}run(s) failed: "
                             f"{', '.join(failed)}; run the same command again to retry them")


def cells_record(cells: list[Cell], out: Path) -> dict:
    """study.json's record of the cells: each one's environment, agent and folder."""
    return {c.label: {"env": c.env.name, "agent": c.agent,
                      "path": str(c.path(out).relative_to(out))} for c in cells}


@contextlib.contextmanager
def ray_until_done(out: Path, manifest: dict, finished: Callable[[], str] | None = None):
    """Ray stopped at the end whatever happens; on Ctrl-C (SIGTERM too, which the command turns
    into it) study.json is written and Interrupted says that the same command goes on, with
    `finished()` (how many cells are done) where given."""
    try:
        yield
    except KeyboardInterrupt:
        write_json(out / STUDY_MANIFEST, manifest)
        where = f": {finished()} in {out}" if finished is not None else f" in {out}"
        raise Interrupted(f"study interrupted{where}; the same command goes on from "
                          "there") from None
    finally:
        stop_ray()


# ---- the job ----

def read_study_record(out: Path) -> dict | None:
    """OUT/study.json, or None where there is none; RunFolderError (one line) if damaged."""
    path = Path(out) / STUDY_MANIFEST
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        why = "empty" if isinstance(error, json.JSONDecodeError) and not error.doc.strip() \
            else "not JSON" if isinstance(error, ValueError) else error.strerror
        raise RunFolderError(f"{path} is damaged ({why}); remove it or give another "
                             "--out") from None
    if not isinstance(data, dict) or not isinstance(data.get("cells", {}), dict):
        found = (f"a JSON {type(data).__name__}, not a map" if not isinstance(data, dict)
                 else "its cells are not a map")
        raise RunFolderError(f"{path} is damaged ({found}); remove it or give another "
                             "--out") from None
    return data


def _read_normalisation(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        data = None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise RunFolderError(f"{path} is damaged (not a JSON map of environments); remove it "
                             "(the study measures it again) or give another --out")
    return data


def check_readable(out: Path) -> dict:
    """The study record of `out`, checked (a JSON map whose cells name env, agent and path,
    of a known suite) with its normalisation.json; RunFolderError (one line) otherwise."""
    path = Path(out) / STUDY_MANIFEST
    manifest = read_study_record(out)
    if manifest is None:
        raise RunFolderError(f"invalid out={str(out)!r}: no {STUDY_MANIFEST}; run `npvdqn "
                             "study` first")
    cells = manifest.get("cells", {})
    bad = [label for label, cell in cells.items() if not isinstance(cell, dict)
           or not all(isinstance(cell.get(k), str) for k in ("env", "agent", "path"))]
    if manifest.get("suite") == "spec" and not (Path(out) / SPEC_FILE).is_file():
        raise RunFolderError(f"invalid out={str(out)!r}: a spec study without its {SPEC_FILE}; "
                             "run `npvdqn study --spec FILE` again")
    if manifest.get("suite") not in (*SUITES, "spec") or bad:
        what = f"cell {bad[0]!r} lacks env, agent or path" if bad else \
            f"suite {manifest.get('suite')!r} is not one of {', '.join(SUITES)}"
        raise RunFolderError(f"{path} is damaged ({what}); remove it and run the study again")
    if (Path(out) / NORMALISATION).is_file():
        _read_normalisation(Path(out) / NORMALISATION)
    else:
        raise RunFolderError(f"invalid out={str(out)!r}: no {NORMALISATION}; run the study "
                             "again to measure it")
    return manifest


def check_kind(out: Path, manifest: dict | None, kind: dict, *, overwrite: bool) -> dict:
    """Refuse to mix studies of another suite or budget in one folder (unless overwrite,
    which clears the folder's runs)."""
    if manifest is None or {k: manifest.get(k) for k in kind} == kind:
        return manifest or {**kind, "cells": {}}
    if not overwrite:
        found = ", ".join(f"{k}={manifest.get(k)}" for k in kind)
        raise ConfigError("out", str(out), f"holds a study with {found}; give another folder "
                                           "or pass --overwrite to replace it")
    shutil.rmtree(Path(out) / RUNS_DIR, ignore_errors=True)
    (Path(out) / NORMALISATION).unlink(missing_ok=True)
    return {**kind, "cells": {}}


def read_stage(out: Path, name: str) -> dict:
    """A stage's record in OUT (power.json, tuning.json, ...) for `npvdqn report`; RunFolderError
    (one line) where the stage has not run or its file is damaged."""
    path = Path(out) / name
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFolderError(f"invalid out={str(out)!r}: no {name}, so the study has not "
                             "finished; run it again") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        data = None
    if not isinstance(data, dict):
        raise RunFolderError(f"{path} is damaged (not a JSON map); run the study again")
    return data


def expected_cells(out: Path, manifest: dict) -> list[Cell]:
    """The cells of the finished study in `out`, with the configs its spec builds: its
    spec.json's (the seeds of the power rule from power.json), or its suite's plan for the
    agents its record names, as quick or pilot as it was run. (The staged studies':
    `jobs.powered.expected_cells`, `jobs.study3.expected_cells`.)"""
    out = Path(out)
    if manifest["suite"] == "spec":
        try:
            spec = parse_spec(json.loads((out / SPEC_FILE).read_text()))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise RunFolderError(f"{out / SPEC_FILE} is damaged ({error}); run `npvdqn study "
                                 "--spec FILE` again") from None
        seeds = spec.seeds.count or read_stage(out, "power.json").get("seeds")
        if isinstance(seeds, bool) or not isinstance(seeds, int):
            raise RunFolderError(f"{out / 'power.json'} is damaged (no seeds); run the study "
                                 "again")
        return _spec_cells(spec, seeds, tuned=_recorded_tuning(out, spec))
    pilot = bool(manifest.get("pilot"))
    agents = () if pilot else tuple(dict.fromkeys(c["agent"] for c in manifest["cells"].values()))
    return plan(manifest["suite"], agents, quick=bool(manifest.get("quick")), pilot=pilot)


def _recorded_tuning(out: Path, spec: StudySpec) -> dict:
    """The settings tuning.json chose per environment, where the spec has a tuning stage;
    RunFolderError (one line) where one is missing or no point of the spec's grid."""
    if spec.tuning is None:
        return {}
    record = read_stage(out, TUNING_FILE)
    tuned = {}
    for env in spec.environments:
        entry = record.get(env.name)
        settings = entry.get("settings") if isinstance(entry, dict) else None
        if settings not in spec.tuning.grid:
            raise RunFolderError(f"{out / TUNING_FILE}: the choice for {env.name} "
                                 f"({settings}) is no point of the spec's tuning grid; run the "
                                 "study again")
        tuned[env.name] = settings
    return tuned


def check_cells(out: Path, manifest: dict, cells: list[Cell]) -> None:
    """Refuse to report a study (RunFolderError, one line naming the cell) unless its record
    names exactly `cells` (what its spec builds) and each holds a finished run of its config,
    by the rule a resumed study skips a cell by (`folders.config_changes`), of 2 or more seeds
    (a report's intervals need them); checked before the report writes anything."""
    out = Path(out)
    recorded = manifest.get("cells", {})
    labels = {c.label: c for c in cells}
    stray = next((label for label in recorded if label not in labels), None)
    if stray is not None:
        what = ("its spec" if manifest["suite"] == "spec" else f"the {manifest['suite']} suite"
                + (" (quick)" if manifest.get("quick") else ""))
        raise RunFolderError(f"invalid out={str(out)!r}: {STUDY_MANIFEST} names cell {stray}, "
                             f"which is no cell of {what}; give the folder of that study")
    for cell in cells:
        path = cell.path(out)
        where = f"invalid out={str(out)!r}: cell {cell.label}"
        if cell.label not in recorded or recorded[cell.label].get("path") != \
                str(path.relative_to(out)):
            raise RunFolderError(f"{where} is not recorded in {STUDY_MANIFEST} at "
                                 f"{path.relative_to(out)}; run the study again")
        if not path.exists():
            raise RunFolderError(f"{where} is missing (no {path}); run the study again to "
                                 "train it: a report needs every cell")
        if not is_complete(path):
            raise RunFolderError(f"{where} is incomplete (no {path / 'summary.json'}); run the "
                                 "study again to train it: a report needs every cell")
        changes = config_changes(read_config(path), cell.config, asker="the study's spec")
        if changes:
            raise RunFolderError(f"{where} is not the study's: {changes[0]}; remove {path} and "
                                 "run the study again to train it as the spec asks")
        if cell.config.seeds < 2:
            raise RunFolderError(f"{where} has 1 seed: a report's intervals need 2 or more a "
                                 "cell; run the study with more seeds")


DEFAULT_OUT = Path("results/study")


@holds_folder("out")  # one process per folder (npvdqn.util.lock)
def study(suite: Suite = "core", agents: tuple[str, ...] = (),
          out: Path = DEFAULT_OUT, quick: bool = False, pilot: bool = False,
          address: str | None = None, overwrite: bool = False, spec: Path | None = None,
          before_cells: bool = False, hours: float | None = None) -> Path:
    """Train every agent on every environment of a suite (10 seeds a cell), then report.

    Args:
        suite: `core` (9 small environments, for this 2-core CPU), `minatar`
            (for a GPU or a Ray cluster), `powered`: the second study
            (results/study2/PLAN.md: tuning, pilot, power analysis and its own agents;
            `npvdqn.jobs.powered`), or `study3`: DQN, Rainbow and PPO with their short
            horizons (results/study3/PLAN.md; `npvdqn.jobs.study3`).
        agents: The agents to run (default: all): dqn, npv-paper, npv, largest, mix, heads3,
            hyperbolic.
        out: Folder of the study: runs/<env>/<agent>/, normalisation.json, study.json,
            report.md, figures/.
        quick: 2 seeds, 2,000 steps, 2 environments: checks the pipeline, says nothing.
        pilot: The npv agent alone on seeds 100-102: the rate at which Q' acts, which sets
            the mix agent's probability (presets.MIX_P).
        address: A Ray cluster's address (`auto`: the one this machine belongs to); default:
            a local Ray on this machine's cores.
        overwrite: Retrain finished cells, and replace a study of another suite or budget.
        spec: A study file (TOML: environments, agents, seeds, hypotheses; docs/studies.md)
            to run instead of a suite; give it its own --out.
        before_cells: A staged suite (`powered`, `study3`): run the stages before the cells
            (tuning, pilot, power analysis) and stop before any cell trains, so that a plan's
            dated section can record what they gave; the same command without it goes on.
        hours: A time budget for this call: a cell starts only while its estimate fits the
            time left (the costliest first, from the seconds per seed-step of OUT's finished
            runs of its environment and learner; one without such a run waits), and the call
            ends when the started cells are done, without the report; the same command goes
            on. For a session or a cluster job of fixed length: no cell is cut short.
    """
    check_hours(hours)
    if before_cells:
        raise ConfigError("before_cells", True, "only for a staged suite: "
                                                f"{', '.join(STAGED_SUITES)}")
    if spec is not None:
        given = [f"--{k}" for k, v in (("suite", suite != "core"), ("agents", agents),
                                       ("quick", quick), ("pilot", pilot)) if v]
        if given:
            raise ConfigError("spec", str(spec), f"names its own study; drop {' '.join(given)}")
        return _spec_study(spec, out, address=address, overwrite=overwrite, hours=hours)
    if suite in STAGED_SUITES:
        raise ConfigError("suite", suite, f"is a staged study ({STAGED_SUITES[suite]}): run it "
                                          f"with `npvdqn study --suite {suite}`")
    start = time.perf_counter()
    out = Path(out)
    cells = plan(suite, agents, quick=quick, pilot=pilot)
    if out.exists() and not out.is_dir():
        raise ConfigError("out", str(out), "is a file; give a folder path")
    kind = {"suite": suite, "quick": quick, "pilot": pilot}
    manifest = check_kind(out, read_study_record(out), kind, overwrite=overwrite)
    todo = [c for c in cells if not is_finished(c, out, overwrite=overwrite)]
    if address and todo:
        reach(address)  # within 30 s, or one line, and nothing created (npvdqn.util.cluster)
    out.mkdir(parents=True, exist_ok=True)
    print(f"study: {suite} suite, {len(cells)} cells ({len(cells) - len(todo)} finished "
          f"already) -> {out}", flush=True)
    if todo:
        start_ray(address, out)
    try:
        measure_random(cells, out)
    except BaseException:
        stop_ray()
        raise
    manifest.setdefault("cells", {}).update(cells_record(cells, out))
    manifest.update(provenance())
    write_json(out / STUDY_MANIFEST, manifest)
    record = manifest.setdefault("train_seconds", {})
    failed: list[str] = []
    try:
        with ray_until_done(out, manifest, lambda: f"{sum(is_finished(c, out) for c in cells)} "
                                                   f"of {len(cells)} cells finished"), \
                time_budget(hours):
            if todo:
                failed = run_cells(todo, out, record=record)
    except BudgetSpent as spent:
        return budget_spent(out, manifest, spent, start)
    manifest["last_call"] = {"cells": len(cells), "trained": len(todo) - len(failed),
                             "failed": failed, "wall_seconds": time.perf_counter() - start,
                             "address": address}
    write_json(out / STUDY_MANIFEST, manifest)
    if pilot:
        _pilot_table(cells, out)
    else:
        from npvdqn.analysis.study import write_study_report

        report = write_study_report(out)
        print(f"study: report {report}", flush=True)
    print(f"study: {len(cells) - len(failed)}/{len(cells)} cells in {out}, "
          f"{time.perf_counter() - start:.0f} s", flush=True)
    if failed:
        raise RunFolderError(f"{len(failed)} cell(s) failed: {', '.join(failed)}; run the "
                             "same command again to retry them")
    return out


def stop_ray() -> None:
    """Shut down the Ray that `start_ray` started, if it is running."""
    import ray

    if ray.is_initialized():
        ray.shutdown()


def staged_study(out: Path, kind: dict, title: str, stages: Callable[[Path, dict], list[Cell]],
                 report: Callable[[Path], Path], *, address: str | None, overwrite: bool,
                 after_cells: Callable[[Path], object] | None = None,
                 before_cells: bool = False, hours: float | None = None) -> Path:
    """A staged study's every stage in `out` (the powered study, study 3): `stages(out,
    record)` runs those before the cells (each run skipped once finished) and returns the
    cells, which train next; `after_cells(out)` records what is read off them (where given);
    `report(out)` writes the report. study.json records `kind`, the cells, the provenance and
    the wall time; Ctrl-C says that the same command goes on where it stopped. With
    `before_cells`, it stops once the stages before the cells are done, no cell trained;
    `hours`, a time budget for this call's runs (the stages' and the cells', `time_budget`)."""
    start = time.perf_counter()
    check_hours(hours)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError("out", str(out), "is a file; give a folder path")
    manifest = check_kind(out, read_study_record(out), kind, overwrite=overwrite)
    if address:
        reach(address)  # within 30 s, or one line, and nothing created (npvdqn.util.cluster)
    out.mkdir(parents=True, exist_ok=True)
    print(f"study: {title} -> {out}", flush=True)
    start_ray(address, out)
    record = manifest.setdefault("train_seconds", {})
    manifest.update(provenance())
    try:
        with ray_until_done(out, manifest), time_budget(hours):
            cells = stages(out, record)
            manifest["cells"] = cells_record(cells, out)
            write_json(out / STUDY_MANIFEST, manifest)
            if before_cells:
                print(f"study: stopped before the cells (--before-cells): {len(cells)} cells "
                      "to train; the same command without --before-cells trains them",
                      flush=True)
                return out
            run_stage(cells, out, record)
            if after_cells is not None:
                after_cells(out)
    except BudgetSpent as spent:
        return budget_spent(out, manifest, spent, start)
    manifest["last_call"] = {"wall_seconds": time.perf_counter() - start, "address": address}
    write_json(out / STUDY_MANIFEST, manifest)
    path = report(out)
    print(f"study: report {path}, {time.perf_counter() - start:.0f} s", flush=True)
    return out


def greedy_share(config: Config) -> float:
    """The expected share of a run's steps that act greedily: 1 − the mean ε of its schedule."""
    import numpy as np

    from npvdqn.core.schedules import epsilon_at

    return 1.0 - float(np.mean(epsilon_at(config, np.arange(config.steps))))


def _pilot_table(cells: list[Cell], out: Path) -> None:
    """The pilot's answer, per environment: the share of training steps on which Q' acted,
    and that share among the greedy steps (where a selector decides; ε-random steps take no
    head's action) — the latter is the mix agent's probability (presets.MIX_P)."""
    table = {}
    for cell in cells:
        frac = read_run(cell.path(out)).summary["short_frac"]
        table[cell.env.name] = {"short_frac": frac,
                                "short_frac_of_greedy_steps": frac / greedy_share(cell.config)}
        print(f"pilot: {cell.env.name}: Q' acted on {frac:.4f} of the training steps, "
              f"{table[cell.env.name]['short_frac_of_greedy_steps']:.4f} of the greedy ones "
              f"(seeds {PILOT_SEED}-{PILOT_SEED + PILOT_SEEDS - 1})", flush=True)
    write_json(Path(out) / "pilot.json", table)


# ---- a study from a spec (`npvdqn study --spec FILE`, npvdqn.experiments.spec) ----

SPEC_PILOT_SEED = 1000
"""The power rule's pilot seeds start here (the study's own seeds start at 0)."""
SPEC_PILOT = "pilot"
SPEC_TUNING = "tuning"


def _spec_env(env: EnvSpec) -> SuiteEnv:
    """The spec's environment as the engine's cells name it."""
    return SuiteEnv(env.name, env.env, env.steps, env.best, env.best_source, "",
                    tuple(env.fields.items()))


def _spec_cells(spec: StudySpec, seeds: int, *, seed: int = 0, stage: str = RUNS_DIR,
                agents: tuple[str, ...] = (), tuned: dict | None = None) -> list[Cell]:
    """Every (environment, agent) cell of `agents` (all: ()); `tuned`: the tuning stage's
    settings per environment."""
    chosen = [a for a in spec.agents if not agents or a.name in agents]
    cells = [Cell(_spec_env(e), a.name, spec.config(e, a, seeds=seeds, seed=seed,
                                                    tuned=(tuned or {}).get(e.name)), stage)
             for e in spec.environments for a in chosen]
    return sorted(cells, key=lambda c: -c.work)


def _spec_tuning(spec: StudySpec, out: Path, normalisation: dict, record: dict) -> dict:
    """The tuning stage, where the spec has one: its agent on every grid point of each
    environment (`tuning/<env>/grid-<i>`, seeds from SPEC_TUNING_SEED); the point of the
    highest mean normalised metric (the first on a tie) is each environment's settings.
    tuning.json keeps every point's mean final and auc and the choice; returns
    {environment: settings}."""
    tuning = spec.tuning
    if tuning is None:
        return {}
    from npvdqn.analysis.scores import seed_scores

    agent = spec.agent(tuning.agent)
    trials = {env.name: [Cell(_spec_env(env), f"grid-{i}",
                              spec.config(env, agent, seeds=tuning.seeds, seed=SPEC_TUNING_SEED,
                                          tuned=point), SPEC_TUNING)
                         for i, point in enumerate(tuning.grid)]
              for env in spec.environments}
    run_stage([c for cells in trials.values() for c in cells], out, record, "tuning")
    table = {}
    for env in spec.environments:
        points = []
        for cell, settings in zip(trials[env.name], tuning.grid, strict=True):
            per_seed = seed_scores(read_run(cell.path(out)), env, normalisation)
            points.append({"point": cell.agent, "settings": settings,
                           **{m: float(v.mean()) for m, v in per_seed.items()}})
        best = max(points, key=lambda p: p[tuning.metric])  # max keeps the first of a tie
        table[env.name] = {"agent": tuning.agent, "metric": tuning.metric, "grid": points,
                           "chosen": best["point"], "settings": best["settings"],
                           "admitted": True, "final": best["final"], "auc": best["auc"]}
        print(f"tuning: {env.name}: {best['point']} ({best['settings']}), {tuning.agent} "
              f"{tuning.metric} {best[tuning.metric]:.3f}", flush=True)
    write_json(Path(out) / TUNING_FILE, table)
    return {name: entry["settings"] for name, entry in table.items()}


def _spec_normalisation(spec: StudySpec, cells: list[Cell], out: Path) -> dict:
    """normalisation.json: the spec's random score where it gives one, else measured."""
    given = {e.name: e for e in spec.environments if e.random is not None}
    table = measure_random([c for c in cells if c.env.name not in given], out) \
        if len(given) < len(spec.environments) else {}
    for name, env in given.items():
        table[name] = {"env": env.env, "given": True, "random": env.random, "random_se": 0.0,
                       "best": env.best, "best_source": env.best_source, "steps": env.steps}
    write_json(Path(out) / NORMALISATION, table)
    return table


def _spec_seeds(spec: StudySpec, out: Path, normalisation: dict, record: dict,
                tuned: dict) -> int:
    """The seeds of a cell: the spec's number, or its power rule from a pilot of every
    hypothesis's agents (power.json): the smallest N in [min, max] whose minimum detectable
    D, at power 0.8 and Holm's first level over the largest family, is at most each
    hypothesis's δ, from the pilot's per-environment variances of its metric."""
    rule = spec.seeds
    if not rule.pilot:
        return rule.count
    from npvdqn.analysis import stats
    from npvdqn.analysis.scores import seed_scores

    agents = tuple(dict.fromkeys(a for h in spec.hypotheses for a in (h.x, h.y)))
    cells = _spec_cells(spec, rule.pilot, seed=SPEC_PILOT_SEED, stage=SPEC_PILOT, agents=agents,
                        tuned=tuned)
    run_stage(cells, out, record, "pilot")
    variances: dict[str, dict[str, float]] = {}
    for metric in {h.metric for h in spec.hypotheses}:
        for env in spec.environments:
            per_agent = []
            for cell in (c for c in cells if c.env.name == env.name):
                values = seed_scores(read_run(cell.path(out)), env, normalisation)[metric]
                per_agent.append(float(np.var(values, ddof=1)))
            variances.setdefault(metric, {})[env.name] = float(np.mean(per_agent))
    families = [h.family for h in spec.hypotheses]
    alpha = stats.ALPHA / max(families.count(f) for f in families)
    seeds = max(stats.seeds_for(list(variances[h.metric].values()), h.delta, alpha=alpha,
                                low=rule.low, high=rule.high) for h in spec.hypotheses)
    write_json(Path(out) / "power.json", {"variances": variances, "alpha": alpha, "power": 0.8,
                                          "seeds": seeds, "pilot_seeds": rule.pilot})
    print(f"study: power rule: {seeds} seeds a cell (pilot of {rule.pilot} seeds)", flush=True)
    return seeds


def _check_environments(spec: StudySpec) -> None:
    """Build each environment once (an id that does not exist: one line, before anything is
    written)."""
    from npvdqn.runners import env_for

    for env in spec.environments:
        try:
            env_for(spec.config(env, spec.agents[0], seeds=1))
        except ConfigError as error:
            raise ConfigError(f"environments[{env.name}].env", error.value,
                              error.allowed) from None


def _spec_study(spec: Path | dict | StudySpec, out: Path, *, address: str | None = None,
                overwrite: bool = False, hours: float | None = None) -> Path:
    """The body of `spec_study`, under the folder's lock."""
    start = time.perf_counter()
    check_hours(hours)
    suite = spec.suite if isinstance(spec, StudySpec) else staged_suite_of(spec)
    if suite:  # before the file is read whole: study 3's takes its environments from another
        raise ConfigError("spec.suite", suite, f"the {suite} study's stages "
                          f"({STAGED_SUITES[suite]}) are not the spec engine's: run it "
                          f"with `npvdqn study --suite {suite}`")
    spec = spec if isinstance(spec, StudySpec) else load_spec(spec)
    out = Path(out)
    if out == DEFAULT_OUT:
        raise ConfigError("out", str(out), "is the core study's folder; give a spec study its "
                                           "own --out")
    if out.exists() and not out.is_dir():
        raise ConfigError("out", str(out), "is a file; give a folder path")
    _check_environments(spec)
    kind = {"suite": "spec", "name": spec.name, "quick": False, "pilot": False}
    manifest = check_kind(out, read_study_record(out), kind, overwrite=overwrite)
    if address:
        reach(address)  # within 30 s, or one line, and nothing created (npvdqn.util.cluster)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / SPEC_FILE, spec.source)
    print(f"study: {spec.name}, {len(spec.environments)} environment(s) × "
          f"{len(spec.agents)} agents -> {out}", flush=True)
    finished = spec.seeds.count and not spec.tuning and all(
        is_finished(c, out, overwrite=overwrite) for c in _spec_cells(spec, spec.seeds.count))
    if not finished:  # Ray only where something may train
        start_ray(address, out)
    record = manifest.setdefault("train_seconds", {})
    manifest.update(provenance())
    failed: list[str] = []
    try:
        with ray_until_done(out, manifest), time_budget(hours):
            failed = _spec_stages_and_cells(spec, out, manifest, record, overwrite=overwrite)
    except BudgetSpent as spent:
        return budget_spent(out, manifest, spent, start)
    manifest["last_call"] = {"wall_seconds": time.perf_counter() - start, "address": address,
                             "failed": failed}
    write_json(out / STUDY_MANIFEST, manifest)
    from npvdqn.analysis.spec_report import write_spec_report

    report = write_spec_report(out)
    print(f"study: report {report}, {time.perf_counter() - start:.0f} s", flush=True)
    if failed:
        raise RunFolderError(f"{len(failed)} cell(s) failed: {', '.join(failed)}; run the "
                             "same command again to retry them")
    return out


def _spec_stages_and_cells(spec: StudySpec, out: Path, manifest: dict, record: dict, *,
                           overwrite: bool) -> list[str]:
    """A spec study's stages and cells (under `_spec_study`'s Ray); the failed cells."""
    probes = _spec_cells(spec, 1)
    normalisation = _spec_normalisation(spec, probes, out)
    tuned = _spec_tuning(spec, out, normalisation, record)
    cells = _spec_cells(spec, _spec_seeds(spec, out, normalisation, record, tuned),
                        tuned=tuned)
    manifest["cells"] = cells_record(cells, out)
    write_json(out / STUDY_MANIFEST, manifest)
    todo = [c for c in cells if not is_finished(c, out, overwrite=overwrite)]
    print(f"study: {len(cells)} cells, {len(cells) - len(todo)} finished already", flush=True)
    return run_cells(todo, out, record=record) if todo else []


spec_study = holds_folder("out")(_spec_study)
"""Run a study from its spec (a TOML file's path, or a dict of the same shape) in `out`:
the random scores, the power rule's pilot if it has one, every (environment, agent) cell as a
Ray task (a finished cell is skipped, so a stopped study goes on where it was), the report.
One process per folder (npvdqn.util.lock); `address`: a Ray cluster's."""
