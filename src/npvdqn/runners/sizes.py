"""Whether a run fits in memory, checked before anything is compiled or allocated.

The training state of every seed is measured exactly, from its shapes alone
(`jax.eval_shape` of the trainer's init: no array is made): the replay memory, the online and
target networks with Adam's two moments, the environments. The outputs are counted from their
record types: each seed-step keeps a `StepRecord` (24 bytes) and an `UpdateMetrics` (5 + 12
bytes per head), for the whole run, on the host. What the estimate leaves out (XLA's working
memory, the result tables) only adds to it, so a run refused here could never have fitted;
one that passes may still run short near the limit.

The limit is the memory this process can use now: the default device's `bytes_limit` on an
accelerator, the system's available memory (`MemAvailable`) on a CPU. `gymnasium:` runs are
not checked (their environments live in Python, outside any estimate).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from npvdqn.config import Config
from npvdqn.errors import ConfigError

if TYPE_CHECKING:
    from npvdqn.runners.base import Trainer

STEP_RECORD_BYTES = 24  # 4 bools, 3 float32, 2 int32 (runners.step.StepRecord)
METRICS_BYTES, METRICS_BYTES_PER_HEAD = 5, 12  # updated, sameq; loss, target_var, q_mean [H]
PPO_METRICS_BYTES = 9  # updated, policy_loss, entropy (core.actor_critic.PPOMetrics)


def _nbytes(tree) -> int:
    import jax
    import numpy as np

    total = 0
    for leaf in jax.tree.leaves(tree):
        if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            total += int(np.prod(leaf.shape)) * 8  # threefry: two uint32 words
        else:
            total += int(np.prod(leaf.shape)) * np.dtype(leaf.dtype).itemsize
    return total


def estimate(config: Config, trainer: Trainer | None = None) -> dict[str, int]:
    """Bytes the run needs at least, by part: `replay` (PPO: the rollout being filled),
    `networks` (online, target, Adam), `other` state (environments, episode totals, keys),
    `outputs` (every step's records). `trainer`: the run's own (`CompiledRunner.trainer`),
    else one is built."""
    import jax

    from npvdqn.runners.base import seed_keys
    from npvdqn.runners.compiled import make_trainer

    trainer = trainer or make_trainer(config)
    state = jax.eval_shape(trainer.init, seed_keys(config))
    learner = state.learner
    replay, networks = _nbytes(learner.buffer), _nbytes(learner.agent)
    per_step = (STEP_RECORD_BYTES + (PPO_METRICS_BYTES if config.is_ppo else METRICS_BYTES)
                + METRICS_BYTES_PER_HEAD * config.num_horizons)
    return {"replay": replay, "networks": networks,
            "other": _nbytes(state) - replay - networks,
            "outputs": config.steps * config.seeds * per_step}


def available() -> tuple[int, str] | None:
    """(bytes, what) this process can use: the device's limit on an accelerator, the
    system's available memory on a CPU; None where it cannot be told."""
    import jax

    if jax.default_backend() != "cpu":
        stats = jax.devices()[0].memory_stats() or {}
        limit = stats.get("bytes_limit")
        return (int(limit), f"{jax.devices()[0].device_kind} memory") if limit else None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "available memory"
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "free memory"
    except (ValueError, OSError, AttributeError):
        return None


def _gb(n: float) -> str:
    return f"{n / 1e9:,.1f} GB" if n >= 1e9 else f"{n / 1e6:,.1f} MB"


def check_fits(config: Config, limit: tuple[int, str] | None = None, *,
               trainer: Trainer | None = None) -> dict[str, int] | None:
    """Raise ConfigError (one line, naming the largest part's field) if the run cannot fit in
    `limit` (default: `available()`); the estimate otherwise (None: not checked). `trainer`:
    the run's own, so that it is not built again."""
    if config.on_host:
        return None
    limit = limit if limit is not None else available()
    if limit is None:
        return None
    parts = estimate(config, trainer)
    need = sum(parts.values())
    have, what = limit
    if need <= have:
        return parts
    per_seed = need / config.seeds
    if config.seeds > 1 and per_seed <= have:  # fewer seeds would fit: name seeds
        field, fewer = "seeds", f"; at most {int(have // per_seed):,} seeds of these fit"
    else:  # one seed does not fit: name the field of its largest part
        largest = max(parts, key=parts.get)
        field = {"replay": "buffer_size", "networks": "hidden"}.get(largest, "steps")
        fewer = ""
    shown = ", ".join(f"{name} {_gb(n)}" for name, n in parts.items() if n >= need / 100)
    raise ConfigError(field, getattr(config, field),
                      f"the run needs at least {_gb(need)} for {config.seeds:,} seed(s) "
                      f"({shown}) and this machine has {_gb(have)} of {what}; lower seeds, "
                      f"steps, buffer_size or hidden{fewer}")
