"""Sweeps over config fields with Ray Tune: a grid and/or a random search, ranked at the end.

    npvdqn sweep sweep.toml --out runs/sweep                  # Ray starts on this machine
    npvdqn sweep sweep.toml --out runs/sweep --address auto   # an existing Ray cluster

The sweep file is TOML:

    [base]                       # any Config fields, shared by every trial
    env = "gridworld"
    seeds = 3
    steps = 20000
    [grid]                       # every combination of these lists
    gamma_short = [0.7, 0.8]
    rule = ["paper", "intent"]
    [random]                     # optional: one draw per trial
    k = {low = 1.0, high = 3.0}  # uniform (integers for an integer field)
    lr = {low = 3e-5, high = 3e-4, log = true}  # log-uniform
    ambiguity = {values = ["range", "gap"]}   # a uniform choice
    [sweep]
    num_samples = 1              # repeats of the grid, each with its own random draws
    seed = 0                     # of the random draws

Every trial's Config is built and validated before Ray starts, so a bad file costs nothing.
The trials are drawn here (not by Ray's samplers) and handed to Ray Tune as one grid, so the
same file always gives the same trials. Without a [random] section, repeat r of the grid trains
fresh seeds (`seed + r * seeds`), so repeats add restarts instead of re-running the same ones.

Each trial is one `npvdqn.api.train` call (its seeds batched in one compiled program, one CPU)
and writes the same run folder as `npvdqn train` under `OUT/trials/<trial>/`; Ray spreads
trials, not steps. On a cluster every node needs npvdqn installed and `OUT` must be a path
that every node can write (a shared file system). The sweep ends with a table ranking the
settings by final greedy return, the mean over seeds with its 95% bootstrap interval
(`OUT/sweep.csv`, `OUT/sweep.md`); repeats of one setting are pooled.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import json
import math
import os
import re
import shutil
import signal
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import pandas as pd
import tyro

from npvdqn.config import Config, ConfigError
from npvdqn.io.folders import check_output_dir, is_complete, read_run
from npvdqn.util.cluster import reach
from npvdqn.util.lock import holds_folder, lent_env

SECTIONS = ("base", "grid", "random", "sweep")
SWEEP_KEYS = ("num_samples", "seed")
TABLE_NAME = "sweep"


class SweepError(ConfigError):
    """The sweep file cannot be run as written; the message names the entry and what to change.

    A ConfigError, so that the CLI reports it in one line with exit code 2 like a bad flag.
    """


@dataclass(frozen=True)
class Trial:
    """One point of the sweep: its name (its folder), the swept values and its full Config."""

    name: str
    setting: dict[str, Any]
    """The swept fields' values (grid and random), without the seed shift of repeats."""
    repeat: int
    config: Config


# ---- the sweep file ----
_FIELDS = {f.name: f for f in dataclasses.fields(Config)}


def _check_type(entry: str, name: str, value: Any) -> Any:
    """TOML value -> the field's Python type; a one-line SweepError names the entry otherwise."""
    default = _FIELDS[name].default
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, tuple) and any(isinstance(v, float) for v in default):
        # A tuple of numbers (gamma_short): a list of them, or one number, read as one.
        items = value if isinstance(value, list) else [value]
        ok = bool(items) and all(isinstance(v, int | float) and not isinstance(v, bool)
                                 for v in items)
        value = tuple(float(v) for v in items) if ok else value
    elif isinstance(default, tuple):
        ok = isinstance(value, list) and all(isinstance(v, int) for v in value)
        value = tuple(value) if ok else value
    else:
        ok = isinstance(value, str)
    if not ok:
        raise SweepError(entry, value, f"{name} takes a {type(default).__name__} "
                                       f"like {json.dumps(default)}")
    return value


def _random_spec(name: str, spec: Any) -> dict:
    entry = f"random.{name}"
    if not isinstance(spec, dict):
        raise SweepError(entry, spec, "give {low = …, high = …} or {values = […]}")
    if set(spec) == {"values"}:
        values = spec["values"]
        if not isinstance(values, list) or not values:
            raise SweepError(entry, values, "values must be a non-empty list")
        return {"values": [_check_type(entry, name, v) for v in values]}
    if set(spec) in ({"low", "high"}, {"low", "high", "log"}):
        low, high, log = spec["low"], spec["high"], spec.get("log", False)
        numbers = all(isinstance(x, int | float) and not isinstance(x, bool) for x in (low, high))
        if not numbers or not low < high or not isinstance(log, bool) or (log and low <= 0):
            raise SweepError(entry, spec, "needs numbers low < high (low > 0 with log = true)")
        _check_type(entry, name, low)
        integer = isinstance(_FIELDS[name].default, int) and not log
        return {"low": low, "high": high, "log": log, "integer": integer}
    raise SweepError(entry, spec, "give {low = …, high = …[, log = true]} or {values = […]}")


def _draw(spec: dict, rng: np.random.Generator) -> Any:
    if "values" in spec:
        return spec["values"][int(rng.integers(len(spec["values"])))]
    low, high = spec["low"], spec["high"]
    if spec["integer"]:
        return int(rng.integers(math.ceil(low), math.floor(high) + 1))
    if spec["log"]:
        return float(np.exp(rng.uniform(math.log(low), math.log(high))))
    return float(rng.uniform(low, high))


def _trial_name(index: int, setting: dict) -> str:
    parts = [f"{k}={_short(v)}" for k, v in setting.items()]
    name = re.sub(r"[^A-Za-z0-9._=,-]+", "-", "_".join([f"t{index:03d}", *parts]))
    return name[:120]


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, tuple):
        return "x".join(map(str, value))
    return str(value)


def read_sweep(path: Path) -> list[Trial]:
    """Parse and validate a sweep file into its trials; raises SweepError before anything runs."""
    path = Path(path)
    try:
        spec = tomllib.loads(path.read_text())
    except OSError as error:
        raise SweepError("config", str(path), f"cannot read it ({error.strerror})") from None
    except tomllib.TOMLDecodeError as error:
        raise SweepError("config", str(path), f"not valid TOML: {error}") from None
    unknown = sorted(set(spec) - set(SECTIONS))
    if unknown:
        raise SweepError("config", str(path), f"unknown section [{unknown[0]}]; "
                                              f"allowed: {', '.join(SECTIONS)}")
    for section in ("base", "grid", "random"):
        unknown = sorted(set(spec.get(section, {})) - set(_FIELDS))
        if unknown:
            raise SweepError(f"{section}.{unknown[0]}", spec[section][unknown[0]],
                             f"unknown Config field; known: {', '.join(_FIELDS)}")
    base = {k: _check_type(f"base.{k}", k, v) for k, v in spec.get("base", {}).items()}
    grid = {}
    for name, values in spec.get("grid", {}).items():
        if not isinstance(values, list) or not values:
            raise SweepError(f"grid.{name}", values, "give a non-empty list of values")
        grid[name] = [_check_type(f"grid.{name}", name, v) for v in values]
    randoms = {name: _random_spec(name, s) for name, s in spec.get("random", {}).items()}
    both = sorted(set(grid) & set(randoms))
    if both:
        raise SweepError(f"random.{both[0]}", spec["random"][both[0]], "already in [grid]")
    options = spec.get("sweep", {})
    unknown = sorted(set(options) - set(SWEEP_KEYS))
    if unknown:
        raise SweepError(f"sweep.{unknown[0]}", options[unknown[0]],
                         f"unknown option; allowed: {', '.join(SWEEP_KEYS)}")
    num_samples, draw_seed = options.get("num_samples", 1), options.get("seed", 0)
    for key, value in (("num_samples", num_samples), ("seed", draw_seed)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (key == "num_samples"):
            raise SweepError(f"sweep.{key}", value,
                             f"must be an integer >= {int(key == 'num_samples')}")
    return _expand(base, grid, randoms, num_samples, np.random.default_rng(draw_seed))


def _expand(base: dict, grid: dict, randoms: dict, num_samples: int,
            rng: np.random.Generator) -> list[Trial]:
    trials = []
    for repeat in range(num_samples):
        for values in itertools.product(*grid.values()):
            setting = dict(zip(grid, values, strict=True))
            setting.update({name: _draw(s, rng) for name, s in randoms.items()})
            fields = {**base, **setting}
            if not randoms and repeat:
                seeds = fields.get("seeds", _FIELDS["seeds"].default)
                fields["seed"] = fields.get("seed", _FIELDS["seed"].default) + repeat * seeds
            name = _trial_name(len(trials), setting)
            try:
                config = Config.from_dict(fields)
            except ConfigError as error:
                raise SweepError(f"trial {name}: {error.field}", error.value,
                                 error.allowed) from None
            trials.append(Trial(name, setting, repeat, config))
    return trials


# ---- running it on Ray ----
def _run_trial(params: dict) -> None:
    """A Ray Tune trainable: train one trial's Config and write its run folder."""
    from ray import tune

    from npvdqn.api import train
    from npvdqn.util.cache import enable_compilation_cache

    enable_compilation_cache()
    trial = params["trial"]
    result = train(Config.from_dict(trial["config"]), out=trial["out"], overwrite=True)
    tune.report({"final_eval_return_mean": result.summary["final_eval_return_mean"]})


def _trial_label(ray_trial) -> str:
    return ray_trial.config["trial"]["name"]


def _progress_callback(total: int):
    """A Ray Tune callback printing one line per finished or failed trial (Ray's own tables
    are turned off: verbose=0)."""
    from ray.tune import Callback

    class Progress(Callback):
        def __init__(self):
            self.ended = 0
            self.start = time.perf_counter()

        def _line(self, trial, what: str) -> None:
            self.ended += 1
            print(f"sweep: [{self.ended}/{total}] {_trial_label(trial)} {what} "
                  f"({time.perf_counter() - self.start:.0f} s)", flush=True)

        def on_trial_complete(self, iteration, trials, trial, **info):
            self._line(trial, "finished")

        def on_trial_error(self, iteration, trials, trial, **info):
            self._line(trial, "FAILED")

    return Progress()


def start_ray(address: str | None, num_cpus: int | None, *,
              env_vars: dict[str, str] | None = None, log_file: Path | None = None) -> None:
    """Ray on a cluster (`address`) or on this machine's cores, quiet; `env_vars` are set in
    every worker process. `log_file`: where Ray's own messages to this process go (a worker
    that died, a task retried; its Python warnings), instead of this command's output."""
    import ray

    if log_file is not None:
        from npvdqn.util.cluster import ray_messages_to

        ray_messages_to(log_file)
    env_vars = {**(env_vars or {}), **lent_env()}  # the tasks may write in the held folders
    light = dict(include_dashboard=False, log_to_driver=False, configure_logging=False,
                 runtime_env={"env_vars": env_vars} if env_vars else None)
    on_sigterm = signal.getsignal(signal.SIGTERM)
    if address:
        ray.init(address=address, **light)
    else:
        ray.init(num_cpus=num_cpus or os.cpu_count() or 1,
                 object_store_memory=100 * 1024**2, **light)  # trials pass no arrays
    if on_sigterm is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_sigterm)  # Ray's exits without a word (npvdqn.cli)


def run_trials(trials: list[Trial], out: Path, *, address: str | None = None,
               max_concurrent: int = 0, num_cpus: int | None = None) -> list[str]:
    """Run every trial with Ray Tune (one CPU each); return the names of the failed ones."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # with verbose=0: no tables from Tune
    import ray
    from ray import tune

    start_ray(address, num_cpus, log_file=out / "ray.log")
    try:
        points = [{"name": t.name, "config": t.config.to_dict(),
                   "out": str((out / "trials" / t.name).resolve())} for t in trials]
        tuner = tune.Tuner(
            tune.with_resources(_run_trial, {"cpu": 1}),
            param_space={"trial": tune.grid_search(points)},
            tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent or None,
                                        trial_dirname_creator=_trial_label,
                                        trial_name_creator=_trial_label),
            run_config=tune.RunConfig(name="tune", storage_path=str((out / "ray").resolve()),
                                      verbose=0, callbacks=[_progress_callback(len(trials))]))
        grid = tuner.fit()
        failed = [r.config["trial"]["name"] for r in grid if r.error is not None]
    finally:
        ray.shutdown()
    # Failed: Ray reported an error, or the trial's folder holds no finished run.
    return [t.name for t in trials
            if t.name in failed or not is_complete(out / "trials" / t.name)]


# ---- the ranking ----
def ranking(trials: list[Trial], out: Path) -> pd.DataFrame:
    """One row per setting, best first: final greedy return mean over seeds with its 95% CI."""
    groups: dict[str, dict] = {}
    for trial in trials:
        path = out / "trials" / trial.name
        key = json.dumps(trial.setting, sort_keys=True, default=str)
        group = groups.setdefault(key, {"setting": trial.setting, "trials": [], "returns": []})
        group["trials"].append(trial.name)
        if is_complete(path):
            summary = read_run(path).summary  # a damaged trial folder: RunFolderError
            group["returns"].extend(summary["final_eval_return_per_seed"])
    from npvdqn.analysis.stats import mean_ci  # SciPy: here, not on every `npvdqn` command

    rows = []
    for group in groups.values():
        returns = group["returns"]
        ci = mean_ci(returns) if returns else None
        rows.append({**{k: _short(v) for k, v in group["setting"].items()},
                     "seeds": len(returns),
                     "final_return": ci.estimate if ci else np.nan,
                     "ci_low": ci.low if ci else np.nan,
                     "ci_high": ci.high if ci else np.nan,
                     "trials": " ".join(group["trials"])})
    table = pd.DataFrame(rows).sort_values("final_return", ascending=False, na_position="last")
    table.insert(0, "rank", np.arange(1, len(table) + 1))
    return table.reset_index(drop=True)


def markdown(table: pd.DataFrame) -> str:
    """The ranking as a Markdown table (numbers to 2 decimals)."""
    def cell(value: Any) -> str:
        return f"{value:.2f}" if isinstance(value, float) else str(value)

    lines = ["| " + " | ".join(table.columns) + " |",
             "|" + "|".join("---" for _ in table.columns) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |"
              for row in table.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def write_ranking(table: pd.DataFrame, out: Path) -> tuple[Path, Path]:
    csv_path, md_path = out / f"{TABLE_NAME}.csv", out / f"{TABLE_NAME}.md"
    table.to_csv(csv_path, index=False)
    md_path.write_text("Settings ranked by final greedy return: mean over seeds, 95% bootstrap "
                       "interval (ci_low, ci_high).\n\n" + markdown(table))
    return csv_path, md_path


# ---- the command ----
@holds_folder("out")  # one process per folder (npvdqn.util.lock)
def sweep(config: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="CONFIG")],
          out: Path = Path("runs/sweep"), address: str | None = None, max_concurrent: int = 0,
          overwrite: bool = False) -> pd.DataFrame:
    """Run a grid or random search over config fields with Ray Tune, then rank the settings.

    Args:
        config: The sweep file (TOML: [base], [grid], [random], [sweep]; see the docs).
        out: Sweep folder: trials/<trial>/ run folders, sweep.csv, sweep.md, ray/ (Ray's logs).
        address: An existing Ray cluster (e.g. `auto` or `ray://host:10001`); default: Ray
            starts its own instance on this machine with one CPU per core.
        max_concurrent: At most this many trials at once (0: as many as there are CPUs).
        overwrite: Replace `out` if it exists and is not empty.
    """
    trials = read_sweep(config)
    if importlib.util.find_spec("ray") is None:
        raise SweepError("sweep", str(config), "needs Ray Tune: pip install 'npvdqn[sweep]'")
    if isinstance(max_concurrent, bool) or max_concurrent < 0:
        raise SweepError("max_concurrent", max_concurrent, "must be an integer >= 0")
    out = Path(out)
    if address:
        reach(address)  # within 30 s, or one line, and nothing created (npvdqn.util.cluster)
    check_output_dir(out, overwrite=overwrite)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    shutil.copyfile(config, out / "sweep.toml")
    where = address or "a local Ray instance"
    print(f"sweep: {len(trials)} trials on {where} -> {out}", flush=True)
    start = time.perf_counter()
    failed = run_trials(trials, out, address=address, max_concurrent=max_concurrent)
    wall_seconds = time.perf_counter() - start
    table = ranking(trials, out)
    write_ranking(table, out)
    (out / "sweep.json").write_text(json.dumps({
        "trials": [t.name for t in trials], "failed": failed, "address": address,
        "wall_seconds": wall_seconds}, indent=2) + "\n")
    print("\n" + markdown(table.drop(columns="trials")))
    print(f"sweep: {len(trials) - len(failed)}/{len(trials)} trials finished in "
          f"{wall_seconds:.1f} s -> {out / 'sweep.md'}")
    if failed:
        raise SystemExit(f"npvdqn: error: {len(failed)} trial(s) failed: {', '.join(failed)}; "
                         f"see {out / 'ray'}")
    return table
