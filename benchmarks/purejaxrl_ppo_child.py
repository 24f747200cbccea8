"""One run of PureJaxRL's `ppo.py` in its own Python, for `benchmarks/ppo_vs_purejaxrl.py`:

    PYTHON benchmarks/purejaxrl_ppo_child.py REQUEST_JSON

PYTHON is a venv with JAX, gymnax, flax, optax and distrax (what `ppo.py` imports; it need
not have npvdqn). The copy of `ppo.py` is loaded unchanged with its `wrappers.py` beside it;
`wrappers.py` imports brax and navix for its other environments, which `ppo.py`'s gymnax path
never touches, so empty stand-ins take their place where they are not installed (as the DQN
bench does for wandb), and `jax.tree_map` (gone from newer JAX) is pointed at `jax.tree.map`.

REQUEST_JSON: {"path" (ppo.py), "config" (the dict its `make_train` takes), "seeds", "seed",
"mode": "curves" | "speed", "repeats" and "warm_up" (speed)}. Prints one JSON line:
- curves: {"episodes": per seed, [[transitions so far, return], …] of every finished episode};
- speed: {"sps": env steps per second of every seed together, the median of `repeats` timed
  calls, "compile_seconds"}. The first timed call is the compiled program's first, as npvdqn's
  runs and the DQN bench's PureJaxRL are timed; "warm_up" makes one untimed call before them
  (how this benchmark timed PureJaxRL until 2026-12-25, docs/speed.md).

Curves train one seed per call of `make_train` compiled once for one key, as `ppo.py`'s own
`__main__` does, and not `ppo.py`'s vmap over keys: with jax/jaxlib 0.10.2 on this CPU and
XLA's concurrency-optimised scheduler on (XLA's default), the vmapped program of 2 seeds never
finishes once it runs 100 updates (51,200 CartPole steps; at 40 updates it does): every XLA
thread waits and none computes. The curves were made so, and a seed's curve does not depend on
which seeds share its program. This process inherits its parent's XLA_FLAGS, which hold
npvdqn's flag that turns the scheduler off (`npvdqn.runners.threads.no_scheduler_hang`); with it
the vmapped program of several seeds finishes, as speed at several seeds needs.
"""

from __future__ import annotations

import importlib.util
import json
import statistics
import sys
import time
import types
from pathlib import Path


def _stand_in(name: str, **attributes) -> None:
    """An empty module `name` with `attributes`, unless its package is really installed."""
    top = sys.modules.get(name.split(".")[0])
    installed = (top.__spec__ is not None if top is not None
                 else importlib.util.find_spec(name.split(".")[0]) is not None)
    if installed:
        return
    module = types.ModuleType(name)
    module.__dict__.update(attributes)
    sys.modules.setdefault(name, module)


def load_ppo(path: str) -> types.ModuleType:
    """PureJaxRL's `ppo.py`, its `wrappers.py` importable beside it."""
    import jax

    if not hasattr(jax, "tree_map"):
        jax.tree_map = jax.tree.map
    for name in ("brax", "brax.envs", "brax.envs.wrappers"):
        _stand_in(name, envs=None)
    _stand_in("brax.envs.wrappers.training", EpisodeWrapper=object, AutoResetWrapper=object)
    _stand_in("navix")
    sys.path.insert(0, str(Path(path).resolve().parent))
    spec = importlib.util.spec_from_file_location("purejaxrl_ppo", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(request: dict) -> dict:
    import jax
    import numpy as np

    module = load_ppo(request["path"])
    config = dict(request["config"], DEBUG=False)
    keys = jax.vmap(jax.random.PRNGKey)(jax.numpy.arange(request["seed"],
                                                         request["seed"] + request["seeds"]))
    start = time.perf_counter()
    if request["mode"] == "curves":
        train = jax.jit(module.make_train(config)).lower(keys[0]).compile()
        compile_seconds = time.perf_counter() - start
        per_seed = [jax.device_get(train(key)["metrics"]) for key in keys]
        info = {name: np.stack([m[name] for m in per_seed]) for name in per_seed[0]}
        return {"episodes": _episodes(info, config, request["seeds"]),
                "compile_seconds": compile_seconds}
    train = jax.jit(jax.vmap(module.make_train(config))).lower(keys).compile()
    compile_seconds = time.perf_counter() - start
    if request["mode"] == "speed":
        if request.get("warm_up", False):
            jax.block_until_ready(train(keys))
        times = []
        for _ in range(request["repeats"]):
            start = time.perf_counter()
            jax.block_until_ready(train(keys))
            times.append(time.perf_counter() - start)
        updates = config["TOTAL_TIMESTEPS"] // config["NUM_STEPS"] // config["NUM_ENVS"]
        steps = updates * config["NUM_STEPS"] * config["NUM_ENVS"] * request["seeds"]
        return {"sps": steps / statistics.median(times), "compile_seconds": compile_seconds}
    raise ValueError(f"mode {request['mode']!r}: allowed curves, speed")


def _episodes(info: dict, config: dict, seeds: int) -> list:
    """Every finished episode of each seed, [transitions so far, return], in order; `info`:
    `ppo.py`'s metrics stacked over seeds, [S, U, T, N]."""
    import numpy as np

    ended = np.asarray(info["returned_episode"], bool)
    episodes = []
    for s in range(seeds):
        # LogWrapper's timestep counts each env's steps; all N advance together, so
        # timestep · N is the seed's transitions so far (PureJaxRL's own DEBUG print).
        steps = np.asarray(info["timestep"][s])[ended[s]] * config["NUM_ENVS"]
        returns = np.asarray(info["returned_episode_returns"][s])[ended[s]]
        order = np.argsort(steps, kind="stable")
        episodes.append([[int(t), float(r)] for t, r in zip(steps[order], returns[order],
                                                             strict=True)])
    return episodes


if __name__ == "__main__":
    print(json.dumps(main(json.loads(sys.argv[1]))))
