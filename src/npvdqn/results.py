"""Results of a training run as tables, and the run folder on disk.

A run folder holds `config.json` (the full config, package versions, git commit, command),
`episodes.csv` (one row per finished training episode), `evals.csv` (one row per greedy
evaluation episode), `train_log.csv` (losses and TD-target variances, averaged per
`log_every` steps) and `summary.json`. Folders are written to a temporary sibling and renamed
into place, so a crash never leaves half a run behind.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from npvdqn.config import Config
from npvdqn.core.schedules import epsilon_at

RUN_FILES = ("config.json", "episodes.csv", "evals.csv", "train_log.csv", "summary.json")
CHECKPOINT_DIR = "checkpoint"  # written into the run folder during training (npvdqn.checkpoint)
PACKAGES = ("npvdqn", "jax", "jaxlib", "flax", "optax", "numpy", "gymnasium", "pandas", "scipy")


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
        "return": np.asarray(steps.episode_return)[pick].astype(np.float64),
        "length": np.asarray(steps.episode_length)[pick],
        "terminated": np.asarray(steps.terminated)[pick],
        "short_frac": np.asarray(steps.episode_short_frac)[pick].astype(np.float64),
        "differ_frac": np.asarray(steps.episode_differ_frac)[pick].astype(np.float64),
    })


def evals_table(config: Config, output) -> pd.DataFrame:
    """One row per greedy evaluation episode: seed, step, episode (index in that evaluation)."""
    returns = np.asarray(output.eval_returns)  # [S, P, E]
    lengths = np.asarray(output.eval_lengths)
    num_seeds, num_evals, num_episodes = returns.shape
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
        "return": returns.ravel().astype(np.float64),
        "length": lengths.ravel(),
        "train_episodes": finished[s.ravel(), p.ravel()],
    })


def head_names(config: Config) -> tuple[str, ...]:
    """Column suffixes of the heads, long first: `long`, then `short` (one short head, the
    paper's) or `short1`, `short2`, … in the order of `gamma_short`."""
    short = len(config.gammas) - 1
    return ("long", *(("short",) if short == 1 else (f"short{i}" for i in range(1, short + 1))))


def train_log_table(config: Config, output) -> pd.DataFrame:
    """Training metrics averaged over bins of `log_every` steps (over the steps that updated)."""
    m = output.metrics
    updated = np.asarray(m.updated)  # [S, T]
    num_seeds, num_steps = updated.shape
    bin_index = np.arange(num_steps) // config.log_every
    num_bins = bin_index[-1] + 1
    columns = {}
    names = head_names(config)
    for h, name in enumerate(names):
        columns[f"loss_{name}"] = np.asarray(m.loss)[..., h]
        columns[f"target_var_{name}"] = np.asarray(m.target_var)[..., h]
        columns[f"q_mean_{name}"] = np.asarray(m.q_mean)[..., h]
    columns["target_var_short_sameq"] = np.asarray(m.target_var_short_sameq)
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
    table["epsilon"] = np.asarray(epsilon_at(config, table["step"].to_numpy() - 1))
    return table


def summarize(config: Config, episodes: pd.DataFrame, evals: pd.DataFrame,
              steps, timings: dict) -> dict:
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
    summary = summarize(config, episodes, evals, output.steps, timings)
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


def check_output_dir(out: Path, *, overwrite: bool, ignore: tuple[str, ...] = ()) -> None:
    """Refuse a non-empty folder unless `overwrite`; called before any training starts.

    Entries named in `ignore` do not count (write_run ignores what the run itself wrote).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputDirError(f"invalid out={str(out)!r}: it is a file; give a folder path")
    if (out.is_dir() and any(p.name not in ignore for p in out.iterdir())
            and not overwrite):
        raise OutputDirError(f"invalid out={str(out)!r}: the folder exists and is not empty; "
                             "give another folder or pass --overwrite to replace it")


def write_run(result: RunResult, out: Path, *, overwrite: bool = False,
              keep: tuple[str, ...] = ()) -> Path:
    """Write the run folder atomically: into a temporary sibling, then renamed into place.

    `keep` names entries that the run wrote into `out` while training (its `checkpoint`
    folder): they are kept, hard-linked (or copied) into the new folder before the rename, so
    they are never absent from both; anything else already in `out` is replaced.
    """
    out = Path(out)
    check_output_dir(out, overwrite=overwrite, ignore=keep)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        meta = {"config": result.config.to_dict(), **result.meta}
        (tmp / "config.json").write_text(json.dumps(meta, indent=2) + "\n")
        result.episodes.to_csv(tmp / "episodes.csv", index=False)
        result.evals.to_csv(tmp / "evals.csv", index=False)
        result.train_log.to_csv(tmp / "train_log.csv", index=False)
        (tmp / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
        for name in keep:
            if (out / name).is_dir():
                shutil.copytree(out / name, tmp / name, copy_function=_link)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out


def _link(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def read_run(path: Path) -> RunResult:
    """Load a run folder written by `write_run` (or `npvdqn train`)."""
    path = Path(path)
    missing = [name for name in RUN_FILES if not (path / name).is_file()]
    if missing:
        raise FileNotFoundError(f"{path} is not a run folder: missing {', '.join(missing)}")
    meta = json.loads((path / "config.json").read_text())
    config = Config.from_dict(meta.pop("config"))
    return RunResult(
        config=config,
        episodes=pd.read_csv(path / "episodes.csv"),
        evals=pd.read_csv(path / "evals.csv"),
        train_log=pd.read_csv(path / "train_log.csv"),
        summary=json.loads((path / "summary.json").read_text()),
        meta=meta,
    )
