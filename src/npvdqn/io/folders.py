"""The run folder on disk, and the folder operations every job shares.

A run folder holds `config.json` (the full config, package versions, git commit, command),
`episodes.csv`, `evals.csv`, `train_log.csv` (npvdqn.io.tables) and `summary.json`, which also
holds the row count and SHA-256 of each CSV and the SHA-256 of config.json. Folders are written
to a temporary sibling and swapped into place in one rename, so a crash never leaves half a run
behind; `read_run` checks every file against `config.json` and `summary.json` and refuses a
damaged or incomplete folder, naming the file. Here too: the checks of an output folder before
training, the staging folder of a run that replaces another, `RunPlace` (`place_for`), the one
owner of a run's staging, swap and cleanup, and atomic JSON records.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import errno
import hashlib
import io
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from npvdqn.config import Config, ConfigError
from npvdqn.errors import RunFolderError
from npvdqn.io.tables import CSV_FILES, EPISODE_COLUMNS, EVAL_COLUMNS, RunResult, train_log_columns
from npvdqn.util.lock import hold

RUN_FILES = ("config.json", "episodes.csv", "evals.csv", "train_log.csv", "summary.json")


CHECKPOINT_DIR = "checkpoint"  # written into the run folder during training (npvdqn.io.checkpoint)


class OutputDirError(ValueError):
    """The output folder cannot be written as asked (it exists and holds files)."""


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


@dataclass(frozen=True)
class RunPlace:
    """Where one run writes, and the one owner of what it leaves there: `out`, its run folder,
    and `work`, where it trains and checkpoints — `out` itself, or the staging folder of a run
    that replaces the run in `out`, swapped in by `write` only when the run has finished."""

    out: Path
    work: Path

    @property
    def replacing(self) -> bool:
        return self.work != self.out

    def write(self, result: RunResult, keep: tuple[str, ...] = ()) -> Path:
        """The finished run into `out` (`write_run`: `keep`, what it wrote into `work` while
        training, comes along; a staging folder is removed after the swap)."""
        return write_run(result, self.out, overwrite=True, keep=keep, kept_in=self.work)

    def stopped(self, *, saved: bool) -> bool:
        """A run that stopped: a replacing run's staging folder goes unless it holds a
        checkpoint to resume from (`saved`), so the old run stays the folder's one run. True
        if it went."""
        if self.replacing and not saved:
            shutil.rmtree(self.work, ignore_errors=True)
            return True
        return False

    def lost(self) -> None:
        """A run that could not write and saved nothing: what it wrote goes (its staging
        folder, or its checkpoint in a folder that held no run), so `out` is as it was."""
        if self.replacing:
            shutil.rmtree(self.work, ignore_errors=True)
        elif not is_complete(self.work):  # it was empty when this run took it
            shutil.rmtree(self.work / CHECKPOINT_DIR, ignore_errors=True)


@contextlib.contextmanager
def place_for(out: Path, *, overwrite: bool) -> Iterator[RunPlace]:
    """Hold `out` (one process per folder, `util.lock`) and give the place of a new run there,
    checked before anything trains (`check_output_dir`): `out` itself, or a fresh staging
    folder beside it when `out` holds a run this one replaces."""
    out = Path(out)
    with hold(out):  # its staging folder is this lock's too
        check_output_dir(out, overwrite=overwrite)
        work = staging_folder(out) if holds_files(out) else out
        if work != out:
            shutil.rmtree(work, ignore_errors=True)  # a replacing run stopped before: afresh
        yield RunPlace(out, work)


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
    changes = config_changes(found.config, config, asker=whose)
    if not changes:
        return True
    raise ConfigError("out", str(path), f"holds a run with other settings than {whose} "
                                        f"({changes[0]}); give another folder or pass "
                                        "--overwrite to replace it")


def config_changes(found: Config, wanted: Config, *, asker: str) -> list[str]:
    """How a finished run's config differs from the one `asker` wants, a phrase a field (its
    seeds first): `it has 1 seeds, ASKER asks 10`, `its lr is 0.001, ASKER asks 0.0001`; empty
    exactly when the two are equal. The one rule by which a job that resumes takes a run as
    its own (`holds_this_run`) and `npvdqn report` takes a study's cell as its spec's."""
    if found == wanted:
        return []
    names = ["seeds", *(f.name for f in dataclasses.fields(Config) if f.name != "seeds")]
    return [f"it has {found.seeds} seeds, {asker} asks {wanted.seeds}" if name == "seeds" else
            f"its {name} is {getattr(found, name)!r}, {asker} asks {getattr(wanted, name)!r}"
            for name in names if getattr(found, name) != getattr(wanted, name)]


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
    config, meta, summary = _read_records(path)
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


def read_config(path: Path) -> Config:
    """The config of the run folder `path`, checked as `read_run` checks it (config.json whole
    and as summary.json records it), without reading its tables."""
    return _read_records(Path(path))[0]


def _read_records(path: Path) -> tuple[Config, dict, dict]:
    """(config, the rest of config.json, summary.json) of a run folder, config.json checked
    against the SHA-256 that summary.json records."""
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
    return config, meta, summary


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
