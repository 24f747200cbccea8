"""Results of a training run as tables, and the run folder on disk.

A run folder holds `config.json` (the full config, package versions, git commit, command),
`episodes.csv` (one row per finished training episode), `evals.csv` (one row per greedy
evaluation episode), `train_log.csv` (losses and TD-target variances, averaged per
`log_every` steps) and `summary.json`, which also holds the row count and SHA-256 of each
CSV and the SHA-256 of config.json. Folders are written to a temporary sibling and swapped
into place in one rename, so a crash never leaves half a run behind; `read_run` checks every
file against `config.json` and `summary.json` and refuses a damaged or incomplete folder,
naming the file.
"""

from __future__ import annotations

import ctypes
import datetime
import errno
import hashlib
import importlib.metadata
import io
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from npvdqn.config import Config, ConfigError
from npvdqn.core.actor_critic import PPO_SHARED_METRICS
from npvdqn.core.agent import HEAD_METRICS, SHARED_METRICS
from npvdqn.core.pqn_member import PQN_SHARED_METRICS, epsilon_at_vector_step
from npvdqn.core.schedules import epsilon_at
from npvdqn.errors import RunFolderError

RUN_FILES = ("config.json", "episodes.csv", "evals.csv", "train_log.csv", "summary.json")
CHECKPOINT_DIR = "checkpoint"  # written into the run folder during training (npvdqn.io.checkpoint)
CSV_FILES = ("episodes.csv", "evals.csv", "train_log.csv")
EPISODE_FIELDS = {"return": "episode_return", "length": "episode_length",
                  "terminated": "terminated", "short_frac": "episode_short_frac",
                  "differ_frac": "episode_differ_frac"}
"""episodes.csv's columns after seed, episode and step: {column: the `StepRecord` field it
keeps of each finished episode} (TensorBoard's `episode/COLUMN` too)."""
EVAL_FIELDS = {"return": "eval_returns", "length": "eval_lengths"}
"""evals.csv's columns after seed, step and episode: {column: the `TrainOutput` field it keeps
of each greedy episode} (TensorBoard's `eval/COLUMN` too)."""
EPISODE_COLUMNS = ("seed", "episode", "step", *EPISODE_FIELDS)
EVAL_COLUMNS = ("seed", "step", "episode", *EVAL_FIELDS, "train_episodes")
PACKAGES = ("npvdqn", "jax", "jaxlib", "flax", "optax", "numpy", "gymnasium", "gymnax", "pandas",
            "scipy")


class OutputDirError(ValueError):
    """The output folder cannot be written as asked (it exists and holds files)."""


@dataclass
class RunResult:
    """A finished run: its config, its tables and its summary."""

    config: Config
    episodes: pd.DataFrame
    evals: pd.DataFrame
    train_log: pd.DataFrame
    summary: dict
    meta: dict = field(default_factory=dict)


def episodes_table(config: Config, steps) -> pd.DataFrame:
    """One row per finished episode: seed, episode (1-based), step (global, 1-based), …"""
    done = np.asarray(steps.done)  # [S, T]
    seed_index, step_index = np.nonzero(done)
    episode = np.zeros_like(step_index)
    for s in range(done.shape[0]):
        mask = seed_index == s
        episode[mask] = np.arange(1, mask.sum() + 1)
    pick = (seed_index, step_index)
    return pd.DataFrame({
        "seed": np.asarray(config.seed_list)[seed_index],
        "episode": episode,
        "step": step_index + 1,
        **{column: _widened(np.asarray(getattr(steps, name))[pick])
           for column, name in EPISODE_FIELDS.items()},
    })


def _widened(values: np.ndarray) -> np.ndarray:
    """Floats as float64 (the CSVs' precision), other values as they are."""
    return values.astype(np.float64) if np.issubdtype(values.dtype, np.floating) else values


def evals_table(config: Config, output) -> pd.DataFrame:
    """One row per greedy evaluation episode: seed, step, episode (index in that evaluation)."""
    num_seeds, num_evals, num_episodes = np.shape(output.eval_returns)  # [S, P, E]
    done = np.asarray(output.steps.done)
    eval_steps = config.eval_every * np.arange(1, num_evals + 1)
    # Training episodes finished by each evaluation, to plot evaluations against episodes.
    finished = np.cumsum(done, axis=1)[:, eval_steps - 1]  # [S, P]
    s, p, e = np.meshgrid(np.arange(num_seeds), np.arange(num_evals), np.arange(num_episodes),
                          indexing="ij")
    return pd.DataFrame({
        "seed": np.asarray(config.seed_list)[s.ravel()],
        "step": eval_steps[p.ravel()],
        "episode": e.ravel(),
        **{column: _widened(np.asarray(getattr(output, name)).ravel())
           for column, name in EVAL_FIELDS.items()},
        "train_episodes": finished[s.ravel(), p.ravel()],
    })


def head_names(config: Config) -> tuple[str, ...]:
    """Column suffixes of the heads, long first: `long`, then `short` (one short head, the
    paper's) or `short1`, `short2`, … in the order of `gamma_short`."""
    short = len(config.gammas) - 1
    return ("long", *(("short",) if short == 1 else (f"short{i}" for i in range(1, short + 1))))


class MetricColumn(NamedTuple):
    """One metric of the train log: a field of `UpdateMetrics`, of one head or of all."""

    field: str
    head: str | None  # the head's name (`head_names`), or None for a shared metric
    index: int | None  # the head's index on the metric's last axis

    @property
    def name(self) -> str:
        """The train log's column: `FIELD_HEAD` (`loss_long`), or `FIELD`."""
        return self.field if self.head is None else f"{self.field}_{self.head}"

    @property
    def tag(self) -> str:
        """The TensorBoard tag: `FIELD/HEAD` (`loss/long`), or `FIELD`."""
        return self.field if self.head is None else f"{self.field}/{self.head}"

    def values(self, metrics) -> np.ndarray:
        """This column's values [..., T] from a metrics tree [..., T] or [..., T, H]."""
        values = np.asarray(getattr(metrics, self.field))
        return values if self.index is None else values[..., self.index]


def metric_columns(config: Config) -> list[MetricColumn]:
    """The train log's metrics in its column order, named from `UpdateMetrics`' own fields:
    each head's (`HEAD_METRICS`, head by head, long first), then the shared ones."""
    per_head = [MetricColumn(field, head, h) for h, head in enumerate(head_names(config))
                for field in HEAD_METRICS]
    shared = PPO_SHARED_METRICS if config.is_ppo else SHARED_METRICS  # PPOMetrics' own
    shared = PQN_SHARED_METRICS if config.is_pqn else shared  # PQNMetrics' own
    return [*per_head, *(MetricColumn(field, None, None) for field in shared)]


def train_log_table(config: Config, output) -> pd.DataFrame:
    """Training metrics averaged over bins of `log_every` steps (over the steps that updated)."""
    m = output.metrics
    updated = np.asarray(m.updated)  # [S, T]
    num_seeds, num_steps = updated.shape
    bin_index = np.arange(num_steps) // config.log_every
    num_bins = bin_index[-1] + 1
    columns = {column.name: column.values(m) for column in metric_columns(config)}  # [S, T]
    rows = []
    for s in range(num_seeds):
        counts = np.bincount(bin_index, weights=updated[s], minlength=num_bins)
        row = {"seed": np.full(num_bins, config.seed_list[s]),
               "step": np.minimum((np.arange(num_bins) + 1) * config.log_every, num_steps),
               "updates": counts.astype(np.int64)}
        for name, values in columns.items():
            sums = np.bincount(bin_index, weights=values[s] * updated[s], minlength=num_bins)
            with np.errstate(invalid="ignore", divide="ignore"):
                row[name] = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        rows.append(pd.DataFrame(row))
    table = pd.concat(rows, ignore_index=True)
    table["epsilon"] = epsilon_column(config, table["step"].to_numpy())
    return table


def epsilon_column(config: Config, steps: np.ndarray) -> np.ndarray:
    """ε after each 1-based step of `steps`; NaN for PPO, which samples its policy instead;
    PQN's of the vector step that made the step (a seed's transitions count its
    `pqn_num_envs` environments' steps)."""
    if config.is_ppo:
        return np.full(len(steps), np.nan)
    if config.is_pqn:
        return np.asarray(epsilon_at_vector_step(config, (steps - 1) // config.pqn_num_envs))
    return np.asarray(epsilon_at(config, steps - 1))


LARGE_Q = 1e6
"""|Q-mean| above which summary.json flags a run (`large_values`) although it stays finite:
no built-in bed can earn a value that large, even undiscounted (CartPole: at most 500; the
gridworld: at least -6·√2 per step for at most 1,000 steps, about -8,500)."""
LARGE_LOSS = LARGE_Q**2
"""The same bound for the TD loss and the TD-target variance (squared units)."""
WATCHED = ("loss", "q_mean", "target_var")
"""The metrics checked for divergence (HEAD_METRICS, [S, T, H]), in the order a tie at one
step is reported."""
LARGE_LIMITS = {"q_mean": LARGE_Q, "loss": LARGE_LOSS, "target_var": LARGE_LOSS}
"""Each watched metric's bound for `large_values` (summary.json's `large_value_limits`)."""


def first_bad_value(config: Config, metrics, *, first_step: int = 0,
                    large: bool = False) -> dict | None:
    """The earliest step (then seed) that updated with a non-finite metric of WATCHED (or,
    with `large`, a finite one beyond LARGE_Q or LARGE_LOSS), as {seed, step, metric,
    value}; None if there is none. `metrics` holds steps `first_step + 1 …` of every seed."""
    updated = np.asarray(metrics.updated, bool)[..., None]  # [S, T, 1]
    found = None
    for name in WATCHED:
        values = np.asarray(getattr(metrics, name), np.float64)  # [S, T, H]
        limit = LARGE_LIMITS[name]
        with np.errstate(invalid="ignore"):
            bad = (np.abs(values) > limit) & np.isfinite(values) if large else ~np.isfinite(values)
        hits = np.argwhere(bad & updated)  # rows (seed, step, head)
        if not len(hits):
            continue
        s, t, h = hits[np.lexsort((hits[:, 2], hits[:, 0], hits[:, 1]))[0]]
        if found is None or (t, s) < found[0]:
            found = (t, s), {"seed": config.seed_list[s], "step": first_step + int(t) + 1,
                             "metric": MetricColumn(name, head_names(config)[h], h).name,
                             "value": float(values[s, t, h])}
    return found[1] if found else None


def describe_bad_value(bad: dict) -> str:
    return f"seed {bad['seed']} at step {bad['step']:,}: {bad['metric']} = {bad['value']:.3g}"


def summarize(config: Config, episodes: pd.DataFrame, evals: pd.DataFrame,
              steps, metrics, timings: dict) -> dict:
    final_step = evals["step"].max()
    final_eval = evals[evals["step"] == final_step].groupby("seed")["return"].mean()
    last_episodes = episodes.groupby("seed").tail(10).groupby("seed")["return"].mean()
    took_short = np.asarray(steps.took_short)
    differed = np.asarray(steps.differed)
    acting_head = np.asarray(steps.acting_head)
    total_steps = config.steps * config.seeds
    return {
        "env": config.env,
        "algo": config.algo,
        "seeds": config.seed_list,
        "steps": config.steps,
        "final_eval_return_mean": float(final_eval.mean()),
        "final_eval_return_per_seed": [float(x) for x in final_eval.to_numpy()],
        "last10_train_return_mean": float(last_episodes.mean()),
        "episodes_per_seed": [int(x) for x in episodes.groupby("seed").size().to_numpy()],
        "acting": config.acting,
        "short_frac": float(took_short.mean()),
        "short_differ_frac": float(differed.mean()),
        # The share of steps each short head acted on (gamma_short's order).
        "short_frac_per_head": [float((acting_head == h).mean())
                                for h in range(1, config.num_horizons)],
        # The first non-finite loss, Q or TD-target variance (a run kept going with
        # on_divergence="warn"), and the first finite one beyond LARGE_Q or LARGE_LOSS.
        "divergence": first_bad_value(config, metrics),
        "large_values": first_bad_value(config, metrics, large=True),
        "large_value_limits": dict(LARGE_LIMITS),
        "compile_seconds": timings.get("compile_seconds"),
        "run_seconds": timings.get("run_seconds"),
        "steps_per_second": (total_steps / timings["run_seconds"]
                             if timings.get("run_seconds") else None),
    }


def from_output(config: Config, output, timings: dict | None = None) -> RunResult:
    """Turn the arrays that `train` returns into the run's tables and summary."""
    timings = timings or {}
    episodes = episodes_table(config, output.steps)
    evals = evals_table(config, output)
    train_log = train_log_table(config, output)
    summary = summarize(config, episodes, evals, output.steps, output.metrics, timings)
    return RunResult(config, episodes, evals, train_log, summary, provenance())


def git_commit() -> str | None:
    """The commit of the checkout this package runs from, if it is one (with '+dirty')."""
    root = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty.strip() else "")


def cpu_model() -> str:
    """The processor's name (floating-point results are bit-identical on the same one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance() -> dict:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "versions": versions,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "git_commit": git_commit(),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": sys.argv,
    }


def write_json(path: Path, data: dict) -> None:
    """Write `data` as JSON through a temporary sibling and a rename, so a kill mid-write keeps
    the previous file whole (a job's manifest, a study's normalisation)."""
    path = Path(path)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def staging_folder(out: Path) -> Path:
    """Where a run that replaces the run in `out` (`overwrite`) trains, checkpoints included,
    until it has finished and is swapped into `out`."""
    out = Path(out)
    return out.parent / f".{out.name}.incoming"


def holds_files(out: Path) -> bool:
    return Path(out).is_dir() and any(Path(out).iterdir())


def check_output_dir(out: Path, *, overwrite: bool, ignore: tuple[str, ...] = ()) -> None:
    """Refuse a folder that cannot hold a run as asked; called before any training starts.

    Refused: the working folder, a folder above it (the file system's root included), a file,
    a non-empty folder unless `overwrite`, and a place this process cannot write. Entries
    named in `ignore` do not count (write_run ignores what the run itself wrote).
    """
    out = Path(out)
    where, here = out.resolve(), Path.cwd().resolve()
    if where == here or where in here.parents:
        raise OutputDirError(f"invalid out={str(out)!r}: it is the working folder or a folder "
                             "above it, which a run folder would replace; give a folder of "
                             "its own, such as runs/train")
    if out.exists() and not out.is_dir():
        raise OutputDirError(f"invalid out={str(out)!r}: it is a file; give a folder path")
    if (out.is_dir() and any(p.name not in ignore for p in out.iterdir())
            and not overwrite):
        raise OutputDirError(f"invalid out={str(out)!r}: the folder exists and is not empty; "
                             "give another folder or pass --overwrite to replace it")
    # The run is written beside `out` and renamed into place; checkpoints may go into `out`.
    parent = next(p for p in (where.parent, *where.parents) if p.exists())
    for folder in (parent, *([where] if where.is_dir() else [])):
        try:
            with tempfile.NamedTemporaryFile(dir=folder, prefix=".npvdqn-write-check."):
                pass
        except OSError as error:
            raise OutputDirError(f"invalid out={str(out)!r}: cannot write in {folder} "
                                 f"({error.strerror}); give a folder you can write") from None


def is_complete(path: Path) -> bool:
    """Run folders are written atomically, so summary.json means the whole folder is there."""
    return (Path(path) / "summary.json").is_file()


def holds_this_run(path: Path, config: Config, *, overwrite: bool, whose: str,
                   again: str = "training again") -> bool:
    """True if `path` holds a finished run of `config` (a job that resumes skips it); False
    if `overwrite`, or it holds none, an unfinished or a damaged run (said in one line starting
    with `again`: it is to be trained again); a finished run of other settings is refused
    (ConfigError on `out`, naming `whose` settings were asked for). Shared by `npvdqn
    reproduce` and `npvdqn study`."""
    if overwrite or not is_complete(path):
        return False
    try:
        found = read_run(path)
    except RunFolderError as error:
        print(f"{again}: {error}", flush=True)
        return False
    if found.config == config:
        return True
    raise ConfigError("out", str(path), f"holds a run with other settings than {whose}; give "
                                        "another folder or pass --overwrite to replace it")


def write_run(result: RunResult, out: Path, *, overwrite: bool = False,
              keep: tuple[str, ...] = (), kept_in: Path | None = None) -> Path:
    """Write the run folder atomically: into a temporary sibling, then swapped into place.

    `keep` names entries that the run wrote while training (its `checkpoint` folder) into
    `kept_in` (default `out`; a staging folder when the run replaces another): they are
    hard-linked (or copied) into the new folder before the swap, so they are never absent
    from both; anything else already in `out` is replaced, and `kept_in` is removed after.
    summary.json records each CSV's row count and SHA-256 and config.json's SHA-256, which
    `read_run` checks.
    """
    out = Path(out)
    kept_in = Path(kept_in) if kept_in is not None else out
    check_output_dir(out, overwrite=overwrite, ignore=keep)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        meta = {"config": result.config.to_dict(), **result.meta}
        config_bytes = (json.dumps(meta, indent=2) + "\n").encode()
        (tmp / "config.json").write_bytes(config_bytes)
        files = {"config.json": {"sha256": hashlib.sha256(config_bytes).hexdigest()}}
        for name, table in zip(CSV_FILES, (result.episodes, result.evals, result.train_log),
                               strict=True):
            data = table.to_csv(index=False).encode()
            (tmp / name).write_bytes(data)
            files[name] = {"rows": len(table), "sha256": hashlib.sha256(data).hexdigest()}
        summary = {**result.summary, "files": files}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        for name in keep:
            if (kept_in / name).is_dir():
                shutil.copytree(kept_in / name, tmp / name, copy_function=_link)
        swap_in(tmp, out)  # the old folder, if any, is now at tmp
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    if kept_in != out:
        shutil.rmtree(kept_in, ignore_errors=True)
    return out


_AT_FDCWD, _RENAME_EXCHANGE = -100, 2


def swap_in(new: Path, out: Path) -> None:
    """Put folder `new` at `out` in one rename; the old `out`, if any, ends up at `new`.

    Linux exchanges the two in one step (renameat2 RENAME_EXCHANGE), so a kill at any moment
    finds either the old folder or the new one at `out`. Where that is not available, two
    renames, with the old folder set aside under `new`'s name plus `.old` in between.
    """
    if not out.exists():
        os.replace(new, out)
        return
    renameat2 = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if renameat2 is not None:
        if renameat2(_AT_FDCWD, os.fsencode(new), _AT_FDCWD, os.fsencode(out),
                     _RENAME_EXCHANGE) == 0:
            return
        code = ctypes.get_errno()
        if code not in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
            raise OSError(code, os.strerror(code), str(out))
    aside = new.with_name(new.name + ".old")
    os.rename(out, aside)
    os.rename(new, out)
    os.rename(aside, new)


def _link(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def read_run(path: Path) -> RunResult:
    """Load a run folder written by `write_run` (or `npvdqn train`), every file checked.

    Each CSV must match the row count and SHA-256 that summary.json records (folders written
    before those were recorded are checked without them), hold its columns, and cover the
    config's seeds with the episodes and evaluations that config.json and summary.json
    imply; anything else raises RunFolderError naming the file.
    """
    path = Path(path)
    missing = [name for name in RUN_FILES if not (path / name).is_file()]
    if missing:
        raise RunFolderError(f"invalid run={str(path)!r}: not a run folder (missing "
                             f"{', '.join(missing)}); give a folder written by npvdqn train")
    meta = _read_json(path, "config.json")
    try:
        config = Config.from_dict(meta.pop("config"))
    except (KeyError, TypeError, ConfigError) as error:
        raise _damaged(path, "config.json", f"no valid config: {error}") from None
    summary = _read_json(path, "summary.json")
    record = summary.get("files", {}).get("config.json") if isinstance(
        summary.get("files"), dict) else None
    if record is not None and hashlib.sha256((path / "config.json").read_bytes()).hexdigest() \
            != record.get("sha256"):
        raise _damaged(path, "config.json", "its SHA-256 differs from the one in summary.json "
                       "(edited after the run?)")
    num_bins = -(-config.steps // config.log_every)
    per_seed = config.num_evals * config.eval_episodes
    episodes = _read_csv(path, "episodes.csv", summary, EPISODE_COLUMNS, config)
    counts = episodes.groupby("seed").size().to_list()
    if "episodes_per_seed" in summary and counts != summary["episodes_per_seed"]:
        raise _damaged(path, "episodes.csv", f"episodes per seed {counts}, summary.json says "
                       f"{summary['episodes_per_seed']}")
    return RunResult(
        config=config,
        episodes=episodes,
        evals=_read_csv(path, "evals.csv", summary, EVAL_COLUMNS, config, rows=per_seed),
        train_log=_read_csv(path, "train_log.csv", summary, train_log_columns(config), config,
                            rows=num_bins),
        summary=summary,
        meta=meta,
    )


def train_log_columns(config: Config) -> tuple[str, ...]:
    return ("seed", "step", "updates", *(c.name for c in metric_columns(config)), "epsilon")


def _damaged(path: Path, name: str, why: str) -> RunFolderError:
    return RunFolderError(f"invalid run={str(path)!r}: {name} is damaged or incomplete ({why}); "
                          "train the run again")


def _read_json(path: Path, name: str) -> dict:
    try:
        data = json.loads((path / name).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise _damaged(path, name, str(error)) from None
    if not isinstance(data, dict):
        raise _damaged(path, name, "not a JSON object")
    return data


def _read_csv(path: Path, name: str, summary: dict, columns: tuple[str, ...], config: Config,
              rows: int | None = None) -> pd.DataFrame:
    """One CSV of the run, checked against summary.json's record, its columns, the seeds and
    `rows` rows per seed."""
    data = (path / name).read_bytes()
    record = summary.get("files", {}).get(name)
    if record is not None and hashlib.sha256(data).hexdigest() != record.get("sha256"):
        raise _damaged(path, name, "its SHA-256 differs from the one in summary.json")
    try:
        table = pd.read_csv(io.BytesIO(data))
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as error:
        raise _damaged(path, name, str(error).strip().splitlines()[0]) from None
    lacking = [c for c in columns if c not in table.columns
               or not pd.api.types.is_numeric_dtype(table[c]) and table[c].dtype != bool]
    if lacking:
        raise _damaged(path, name, f"no numeric column {lacking[0]!r}")
    if record is not None and len(table) != record.get("rows"):
        raise _damaged(path, name, f"{len(table)} rows, summary.json says {record.get('rows')}")
    seeds = sorted(set(table["seed"].tolist()))
    # A seed may finish no training episode, so episodes.csv may lack one; no other file may.
    if not set(seeds) <= set(config.seed_list) or rows is not None and seeds != config.seed_list:
        raise _damaged(path, name, f"seeds {seeds}, config.json says {config.seed_list}")
    if rows is not None and len(table) != rows * config.seeds:
        raise _damaged(path, name, f"{len(table)} rows, the config implies {rows * config.seeds}")
    return table
