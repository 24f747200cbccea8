"""Checkpoints of a whole training run, written atomically, and resuming a killed run from one.

A checkpoint is one file, `OUT/checkpoint/state.msgpack` (Flax's msgpack serialisation): the
config, the number of finished evaluation periods, the batched `RunnerState` after them
(online and target networks, Adam state, replay memory, environment state, episode totals and
the keys of every seed) and the outputs of the finished periods, from which the results tables
are built, so a resumed run writes the same `episodes.csv`, `evals.csv` and `train_log.csv` as
the same run uninterrupted.

Typed PRNG keys are stored as their raw `key_data` with the name of their implementation and
wrapped again on loading; the tree structure, shapes and dtypes are checked against those of
the config's own `init` and `period` functions, so a checkpoint cannot be resumed into a
program it does not fit. The file is written to a temporary sibling, flushed to disk and then
renamed over the previous one (`os.replace`), so a crash mid-write leaves the last complete
checkpoint in place.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.config import Config
from npvdqn.results import CHECKPOINT_DIR, RunResult
from npvdqn.trainer import PeriodOutput, RunnerState, make_trainer, seed_keys

STATE_FILE = "state.msgpack"
FORMAT = "npvdqn-checkpoint/1"


class CheckpointError(Exception):
    """A saved agent cannot be loaded, resumed or used as asked; the message says why.

    Not a ValueError, for the reason given at ConfigError: the CLI reports it in one line.
    """


class Checkpoint(NamedTuple):
    """A run stopped after `periods_done` evaluation periods: enough to continue it exactly."""

    config: Config
    periods_done: int
    runners: RunnerState  # batched over seeds, jax arrays
    outputs: list[PeriodOutput]  # numpy, one per finished period (empty if not loaded)


def _is_key(x) -> bool:
    return jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _key_impl(runners: RunnerState) -> str | None:
    keys = [leaf for leaf in jax.tree.leaves(runners) if _is_key(leaf)]
    return str(jax.random.key_impl(keys[0])) if keys else None


def to_bytes(checkpoint: Checkpoint) -> bytes:
    """Serialise a checkpoint (keys as raw key data, every leaf as a numpy array)."""
    raw = jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x,
                       checkpoint.runners)
    outputs = (jax.tree.map(lambda *xs: np.stack(xs), *checkpoint.outputs)
               if checkpoint.outputs else None)
    return flax.serialization.msgpack_serialize({
        "format": FORMAT,
        "config": checkpoint.config.to_json(),
        "periods_done": int(checkpoint.periods_done),
        "key_impl": _key_impl(checkpoint.runners) or "",
        "runners": flax.serialization.to_state_dict(jax.device_get(raw)),
        "outputs": flax.serialization.to_state_dict(outputs) if outputs else {},
    })


def save(path: str | Path, checkpoint: Checkpoint) -> Path:
    """Write the checkpoint file atomically: temporary sibling, fsync, then `os.replace`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = to_bytes(checkpoint)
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


def _fit(template, state: dict, what: str, impl: str, *, leading: tuple[int, ...] = ()):
    """`state` in the template's structure, checked leaf by leaf against its shapes and dtypes
    (with a `leading` axis), the keys wrapped again."""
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
            shape, dtype = (*leading, *want.shape, *jax.random.key_data(
                jax.random.key(0, impl=impl)).shape), np.dtype(np.uint32)
        else:
            shape, dtype = (*leading, *want.shape), np.dtype(want.dtype)
        if got.shape != shape or got.dtype != dtype:
            raise CheckpointError(f"the checkpoint's {what} do not fit this version's program "
                                  f"(an array {got.dtype}{list(got.shape)}, expected "
                                  f"{dtype}{list(shape)})")
        leaves.append(jax.random.wrap_key_data(got, impl=impl) if _is_key(want) else got)
    return jax.tree.unflatten(treedef, leaves)


def from_bytes(data: bytes, *, with_outputs: bool = True) -> Checkpoint:
    """Rebuild a checkpoint; the runners come back as jax arrays, the outputs as numpy."""
    try:
        state = flax.serialization.msgpack_restore(data)
    except Exception as error:  # msgpack raises several unrelated types on a damaged file
        raise CheckpointError(f"the checkpoint file is damaged ({error})") from error
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"not an npvdqn checkpoint (expected format {FORMAT})")
    config = Config.from_dict(json.loads(state["config"]))
    trainer = make_trainer(config)
    keys = seed_keys(config)
    impl = state["key_impl"] or str(jax.random.key_impl(keys))
    runner_template = jax.eval_shape(trainer.init, keys)
    runners = _fit(runner_template, state["runners"], "training state", impl)
    runners = jax.device_put(runners)
    periods_done = int(state["periods_done"])
    outputs: list[PeriodOutput] = []
    if with_outputs and periods_done:
        output_template = jax.eval_shape(trainer.period, runner_template, keys, jnp.int32(0))[1]
        stacked = _fit(output_template, state["outputs"], "period outputs", impl,
                       leading=(periods_done,))
        outputs = [jax.tree.map(lambda x, i=i: x[i], stacked) for i in range(periods_done)]
    return Checkpoint(config, periods_done, runners, outputs)


def checkpoint_file(path: str | Path) -> Path:
    """The checkpoint file of a run folder, of its checkpoint folder, or the file itself."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"invalid run={str(path)!r}: no such file or folder")
    for candidate in (path / CHECKPOINT_DIR / STATE_FILE, path / STATE_FILE, path):
        if candidate.is_file():
            return candidate
    raise CheckpointError(f"invalid run={str(path)!r}: not a run folder with a checkpoint "
                          f"(no {CHECKPOINT_DIR}/{STATE_FILE}; train it with `npvdqn train`)")


def load(path: str | Path, *, with_outputs: bool = True) -> Checkpoint:
    """Load the checkpoint of a run folder (see `checkpoint_file` for what `path` may be)."""
    return from_bytes(checkpoint_file(path).read_bytes(), with_outputs=with_outputs)


def supported(config: Config) -> bool:
    """Whether runs of this config can be checkpointed: compiled (JAX) environments only; a
    `gymnasium:` environment's state lives in Python objects on the host."""
    return not config.env.startswith("gymnasium:")


class Checkpointer:
    """A PeriodObserver that saves the run every `checkpoint_every` steps and at the end.

    The file is `out/checkpoint/state.msgpack`; `writes` tells `api.train` to keep that folder
    when it writes the run folder at the end. `outputs` are those of the periods before the
    first observed one (a resumed run's), so that every checkpoint holds the whole run so far.
    """

    writes = (CHECKPOINT_DIR,)

    def __init__(self, config: Config, out: str | Path, *,
                 outputs: Sequence[PeriodOutput] = ()):
        self.config = config
        self.path = Path(out) / CHECKPOINT_DIR / STATE_FILE
        self.outputs = list(outputs)

    def due(self, periods_done: int) -> bool:
        every = self.config.checkpoint_every
        steps = periods_done * self.config.eval_every
        return periods_done == self.config.num_evals or (every > 0 and steps % every == 0)

    def __call__(self, periods_done: int, output: PeriodOutput, runners: Any) -> None:
        self.outputs.append(output)
        if len(self.outputs) != periods_done:
            raise CheckpointError(f"the checkpointer saw {len(self.outputs)} periods, the run "
                                  f"{periods_done}: give it the outputs of a resumed run")
        if not self.due(periods_done):
            return
        if not isinstance(runners, RunnerState):
            raise CheckpointError("checkpoints need the whole training state on this process; "
                                  "this runner does not provide it (train without workers)")
        save(self.path, Checkpoint(self.config, periods_done, runners, self.outputs))


def load_for_resume(run: str | Path) -> Checkpoint:
    """The last checkpoint of the stopped run in folder `run`; refused if the run is finished."""
    checkpoint = load(run)
    config = checkpoint.config
    if checkpoint.periods_done >= config.num_evals:
        raise CheckpointError(f"invalid resume={str(run)!r}: the run is finished "
                              f"({config.steps:,} of {config.steps:,} steps); nothing to resume")
    return checkpoint


def resume(run: str | Path, *, progress: bool = False,
           observers: Sequence[Any] = ()) -> RunResult:
    """Continue the stopped run in folder `run` from its last checkpoint, with its stored config.

    The run folder is written as if the run had never stopped (the timings in summary.json are
    those of the resumed part), and checkpoints go on at the stored `checkpoint_every`.
    """
    from npvdqn.api import train

    checkpoint = load_for_resume(run)
    saver = Checkpointer(checkpoint.config, run, outputs=checkpoint.outputs)
    return train(checkpoint.config, out=run, overwrite=True, progress=progress,
                 observers=[saver, *observers], start_from=checkpoint)
