"""Checkpoints of a whole training run, written atomically, and resuming a killed run from one.

A checkpoint is a folder, `OUT/checkpoint/` (`.OUT.incoming/checkpoint/` while an
`--overwrite` run trains beside the run it replaces; see `resume_folders`), of Flax msgpack
files:

- `state.msgpack`: the config, the number of finished evaluation periods, the batched training
  state after them (online and target networks, Adam state, replay memory, environment state,
  episode totals and the keys of every seed: `RunnerState` for the compiled beds,
  `host.HostRunners` plus the pickled Gymnasium environments for `gymnasium:` runs) and a run
  id;
- `periods/00000.msgpack`, …: the output of each finished period (with the same run id), from
  which the results tables are built, so a resumed run writes the same `episodes.csv`,
  `evals.csv` and `train_log.csv` as the same run uninterrupted.

Each period file is written once, when the first checkpoint after its period is saved, so a
save costs the periods since the last one plus the state, not the whole run so far. Every file
is written to a temporary sibling, flushed to disk and renamed over the old one
(`os.replace`), period files before the state file, so a crash mid-write leaves the last
complete checkpoint in place; a period file of another run (another id) is never read.

Typed PRNG keys are stored as their raw `key_data` with the name of their implementation and
wrapped again on loading; the tree structure, shapes and dtypes are checked against those of
the config's own programs, so a checkpoint cannot be resumed into a program it does not fit.
A `gymnasium:` run's environments are stored with pickle: load only checkpoints you trust (as
with any pickle, or `torch.load`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.config import Config
from npvdqn.errors import CheckpointError
from npvdqn.io.folders import CHECKPOINT_DIR, RunPlace, staging_folder
from npvdqn.runners import PeriodOutput, Runner, make_runner
from npvdqn.runners.base import seed_keys
from npvdqn.util.lock import hold

STATE_FILE = "state.msgpack"
PERIODS_DIR = "periods"
FORMAT = "npvdqn-checkpoint/3"


class Checkpoint(NamedTuple):
    """A run stopped after `periods_done` evaluation periods: enough to continue it exactly."""

    config: Config
    periods_done: int
    runners: Any  # the runner's state (compiled.RunnerState, host.HostRunners), batched
    outputs: list[PeriodOutput]  # numpy, one per finished period (empty if not loaded)
    host_envs: bytes = b""  # a gymnasium: run's pickled environments
    run_id: str = ""  # ties the period files to the state file; new for each fresh run
    resumable: bool = True  # False where the runner could not save all it needs to go on


def new_run_id() -> str:
    return uuid.uuid4().hex


def _is_key(x) -> bool:
    return jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _key_impl(tree) -> str | None:
    keys = [leaf for leaf in jax.tree.leaves(tree) if _is_key(leaf)]
    return str(jax.random.key_impl(keys[0])) if keys else None


def _raw(tree) -> dict:
    """A pytree as a state dict of numpy arrays, keys as their raw key data."""
    raw = jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)
    return flax.serialization.to_state_dict(jax.device_get(raw))


def state_bytes(checkpoint: Checkpoint) -> bytes:
    """The state file's bytes (everything but the period outputs)."""
    return flax.serialization.msgpack_serialize({
        "format": FORMAT,
        "run_id": checkpoint.run_id,
        "config": checkpoint.config.to_json(),
        "periods_done": int(checkpoint.periods_done),
        "key_impl": _key_impl(checkpoint.runners) or "",
        "runners": _raw(checkpoint.runners),
        "host_envs": checkpoint.host_envs,
        "resumable": checkpoint.resumable,
    })


def period_bytes(run_id: str, output: PeriodOutput) -> bytes:
    return flax.serialization.msgpack_serialize({"format": FORMAT, "run_id": run_id,
                                                 "output": _raw(output)})


def write_atomic(path: Path, data: bytes) -> Path:
    """Write `data` to `path` atomically: temporary sibling, fsync, then `os.replace`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes it private; a checkpoint reads like the run files
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    return path


def period_file(folder: Path, index: int) -> Path:
    return folder / PERIODS_DIR / f"{index:05d}.msgpack"


def save(folder: str | Path, checkpoint: Checkpoint, *, periods_from: int = 0) -> Path:
    """Write the checkpoint into `folder`: the period files from index `periods_from` on (the
    earlier ones are already there, from the same run), then the state file; all atomically."""
    folder = Path(folder)
    if len(checkpoint.outputs) != checkpoint.periods_done:
        raise CheckpointError(f"a checkpoint after {checkpoint.periods_done} periods needs their "
                              f"{checkpoint.periods_done} outputs, got {len(checkpoint.outputs)}")
    run_id = checkpoint.run_id or new_run_id()
    for index in range(periods_from, checkpoint.periods_done):
        write_atomic(period_file(folder, index), period_bytes(run_id, checkpoint.outputs[index]))
    write_atomic(folder / STATE_FILE, state_bytes(checkpoint._replace(run_id=run_id)))
    return folder


def _fit(template, state: dict, what: str, impl: str):
    """`state` in the template's structure, checked leaf by leaf against its shapes and dtypes,
    the keys wrapped again."""
    try:
        restored = flax.serialization.from_state_dict(template, state)
    except (KeyError, ValueError, TypeError) as error:
        raise CheckpointError(f"the checkpoint's {what} do not fit this version's program "
                              f"({error})") from error
    template_leaves, treedef = jax.tree.flatten(template)
    restored_leaves = jax.tree.leaves(restored)
    if len(restored_leaves) != len(template_leaves):
        raise CheckpointError(f"the checkpoint's {what} do not fit this version's program "
                              f"({len(restored_leaves)} arrays, expected "
                              f"{len(template_leaves)})")
    leaves = []
    for want, got in zip(template_leaves, restored_leaves, strict=True):
        got = np.asarray(got)
        if _is_key(want):
            shape, dtype = (*want.shape, *jax.random.key_data(
                jax.random.key(0, impl=impl)).shape), np.dtype(np.uint32)
        else:
            shape, dtype = tuple(want.shape), np.dtype(want.dtype)
        if got.shape != shape or got.dtype != dtype:
            raise CheckpointError(f"the checkpoint's {what} do not fit this version's program "
                                  f"(an array {got.dtype}{list(got.shape)}, expected "
                                  f"{dtype}{list(shape)})")
        leaves.append(jax.random.wrap_key_data(got, impl=impl) if _is_key(want) else got)
    return jax.tree.unflatten(treedef, leaves)


def _restore(data: bytes, what: str) -> dict:
    try:
        state = flax.serialization.msgpack_restore(data)
    except Exception as error:  # msgpack raises several unrelated types on a damaged file
        raise CheckpointError(f"the checkpoint's {what} is damaged ({error})") from error
    found = state.get("format") if isinstance(state, dict) else None
    if isinstance(found, str) and found.startswith("npvdqn-checkpoint/") and found != FORMAT:
        raise CheckpointError(f"the checkpoint's {what} has format {found}, written by another "
                              f"version of npvdqn; this one reads {FORMAT}")
    if found != FORMAT:
        raise CheckpointError(f"not an npvdqn checkpoint (expected format {FORMAT} in its "
                              f"{what})")
    return state


class Progress(NamedTuple):
    """How far a checkpoint's run got, read from its state file without building its runner."""

    config: Config
    periods_done: int

    @property
    def finished(self) -> bool:
        return self.periods_done >= self.config.num_evals


def _read_state(folder: Path) -> tuple[dict, Config]:
    state = _restore((folder / STATE_FILE).read_bytes(), "state file")
    return state, Config.from_dict(json.loads(state["config"]))


def load_folder(folder: Path, *, with_outputs: bool = True, runner: Runner | None = None
                ) -> tuple[Checkpoint, Runner]:
    """Rebuild a checkpoint (the state as jax arrays, the outputs as numpy), checked against
    the programs of `runner` (built from the stored config if not given); returns both, so
    that the run's one runner is handed on."""
    state, config = _read_state(folder)
    if runner is None:
        runner = make_runner(config)
    elif runner.config != config:
        raise CheckpointError(f"the checkpoint in {folder} holds a run of another config than "
                              "the runner it was loaded for")
    runner_template, output_template = runner.templates()
    impl = state["key_impl"] or str(jax.random.key_impl(seed_keys(config)))
    runners = jax.device_put(_fit(runner_template, state["runners"], "training state", impl))
    periods_done, run_id = int(state["periods_done"]), str(state["run_id"])
    outputs: list[PeriodOutput] = []
    for index in range(periods_done if with_outputs else 0):
        path = period_file(folder, index)
        if not path.is_file():
            raise CheckpointError(f"the checkpoint is incomplete: {path} is missing")
        period = _restore(path.read_bytes(), f"period {index} file")
        if period["run_id"] != run_id:
            raise CheckpointError(f"the checkpoint is inconsistent: {path} belongs to another "
                                  "run than its state file")
        outputs.append(jax.device_get(_fit(output_template, period["output"],
                                           "period outputs", impl)))
    return Checkpoint(config, periods_done, runners, outputs, bytes(state["host_envs"]), run_id,
                      bool(state["resumable"])), runner


def checkpoint_folder(path: str | Path) -> Path:
    """The checkpoint folder of a run folder, the checkpoint folder itself, or that of its
    state file."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"invalid run={str(path)!r}: no such file or folder")
    for candidate in (path / CHECKPOINT_DIR, path, path.parent):
        if (candidate / STATE_FILE).is_file():
            return candidate
    raise CheckpointError(f"invalid run={str(path)!r}: not a run folder with a checkpoint "
                          f"(no {CHECKPOINT_DIR}/{STATE_FILE}): train it with `npvdqn train`, "
                          "or from Python with npvdqn.train(config, out=DIR, checkpoints=True)")


def load(path: str | Path, *, with_outputs: bool = True) -> Checkpoint:
    """Load the checkpoint of a run folder (see `checkpoint_folder` for what `path` may be)."""
    return load_with_runner(path, with_outputs=with_outputs)[0]


def load_with_runner(path: str | Path, *, with_outputs: bool = True
                     ) -> tuple[Checkpoint, Runner]:
    """`load`, and the runner of the stored config it was checked with (one process's: a
    resumed run trains with it, a saved agent plays with it)."""
    return load_folder(checkpoint_folder(path), with_outputs=with_outputs)


def read_progress(path: str | Path) -> Progress:
    """The stored config and finished periods of a run folder's checkpoint; no runner is built
    and no state is checked (see `load` for that)."""
    state, config = _read_state(checkpoint_folder(path))
    return Progress(config, int(state["periods_done"]))


class Checkpointer:
    """A PeriodObserver that saves the run every `checkpoint_every` steps and at the end.

    The folder is `out/checkpoint/`; `writes` tells `api.train` to keep it when it writes the
    run folder at the end. `resumed` is the checkpoint a resumed run started from: its outputs
    and period files are the run's first ones, its run id is kept.
    """

    writes = (CHECKPOINT_DIR,)

    def __init__(self, runner: Runner, out: str | Path, *, resumed: Checkpoint | None = None):
        self.runner = runner  # the run's own: it says what of the state a checkpoint keeps
        self.config = runner.config
        self.folder = Path(out) / CHECKPOINT_DIR
        self.outputs = list(resumed.outputs) if resumed else []
        self.run_id = resumed.run_id if resumed else new_run_id()
        self.saved = len(self.outputs)  # period files on disk that belong to this run

    def due(self, periods_done: int) -> bool:
        every = self.config.checkpoint_every
        steps = periods_done * self.config.eval_every
        return periods_done == self.config.num_evals or (every > 0 and steps % every == 0)

    def __call__(self, periods_done: int, output: PeriodOutput, runners: Any) -> None:
        self.outputs.append(output)
        if len(self.outputs) != periods_done:
            raise CheckpointError(f"the checkpointer saw {len(self.outputs)} periods, the run "
                                  f"{periods_done}: give it the checkpoint of a resumed run")
        if not self.due(periods_done):
            return
        if runners is None:
            raise CheckpointError("checkpoints need the whole training state on this process; "
                                  "this runner does not provide it (train without workers)")
        state, extra = self.runner.saved_state(runners)
        save(self.folder, Checkpoint(self.config, periods_done, state, self.outputs,
                                     extra or b"", self.run_id, resumable=extra is not None),
             periods_from=self.saved)
        self.saved = periods_done


def run_folder(path: str | Path) -> Path:
    """The run folder of `npvdqn train --resume PATH` (see `resume_folders`), found without
    changing anything (the folder whose lock a resume holds)."""
    path = Path(path)
    if (path / STATE_FILE).is_file() or path.name == STATE_FILE:
        folder = path if path.is_dir() else path.parent
        if folder.name != CHECKPOINT_DIR:
            raise CheckpointError(f"invalid resume={str(path)!r}: a checkpoint outside a run "
                                  f"folder; give the folder that holds {CHECKPOINT_DIR}/")
        return folder.parent
    return path


def resume_folders(path: str | Path) -> tuple[Path, Path]:
    """`(out, work)` for `npvdqn train --resume PATH`: the run folder the resumed run is
    written to, and the folder whose checkpoint it continues.

    PATH may be the run folder, its checkpoint folder or the state file (`out` is the run
    folder in each case, so results never land inside `checkpoint/`). `work` is `out`, or
    the staging folder beside it (`folders.staging_folder`) where an `--overwrite` run that
    was stopped before it finished left its checkpoint: that run is the one continued, and it
    replaces `out` when it finishes. A staging folder whose run had finished is left-over
    debris of the final swap and is removed.
    """
    out = run_folder(path)
    staging = staging_folder(out)
    if (staging / CHECKPOINT_DIR / STATE_FILE).is_file():
        if not read_progress(staging).finished:
            return out, staging
        shutil.rmtree(staging)
    return out, out


@contextlib.contextmanager
def place_for_resume(run: str | Path) -> Iterator[RunPlace]:
    """Hold the run folder of `run` (one process per folder) and give the place the resumed
    run continues in (`resume_folders`)."""
    with hold(run_folder(run)):
        yield RunPlace(*resume_folders(run))


def load_for_resume(run: str | Path) -> tuple[Checkpoint, Runner]:
    """The last checkpoint of the stopped run in folder `run`, and the runner that continues
    it (`load_with_runner`); refused if the run is finished."""
    checkpoint, runner = load_with_runner(run)
    config = checkpoint.config
    if checkpoint.periods_done >= config.num_evals:
        raise CheckpointError(f"invalid resume={str(run)!r}: the run is finished "
                              f"({config.steps:,} of {config.steps:,} steps); nothing to resume")
    if not checkpoint.resumable:
        raise CheckpointError(f"invalid resume={str(run)!r}: its environments could not be "
                              "pickled when it was saved, so the run cannot continue exactly")
    return checkpoint, runner
