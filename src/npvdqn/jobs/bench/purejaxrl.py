"""One timed case of PureJaxRL's DQN, in a fresh process: `npvdqn bench --purejaxrl PATH` runs

    PYTHON src/npvdqn/jobs/bench/purejaxrl.py REQUEST_JSON

once per case (seeds, XLA threads), where PYTHON is `--purejaxrl-python` (default: npvdqn's
own). That Python needs only JAX and what the copy of PureJaxRL's `dqn.py` imports (gymnax,
flashbax, chex); it need not have npvdqn, which cannot share an environment with gymnax 1.x
(gymnax 1.x pins gymnasium < 1.4). So this file imports the standard library and
JAX only, and takes `npvdqn.runners.threads` by its path (it imports JAX alone).

REQUEST_JSON: {"path", "config" (the dict `make_train` takes), "seeds", "repeats", "threads"
("one": one XLA thread, as npvdqn's one-process runs; "default": XLA's thread per core),
"trace_only" (only trace the run, to check in seconds that this Python can run it)}.
Prints one JSON line: the timing ({"sps", "sps_min", "sps_max", "compile_seconds", "jax",
"gymnax"}; only the versions when trace_only), or {"error": …} when this Python cannot run the
script (a missing package, or a `step` that returns another number of values than the script
unpacks).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import re
import statistics
import sys
import time
import types
from pathlib import Path

THREADS = Path(__file__).resolve().parents[2] / "runners" / "threads.py"  # npvdqn/runners/


def _module(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def step_values(gymnax) -> int:
    """How many values this gymnax's `env.step` returns: 5 (gymnax 0.0.x: obs, state, reward,
    done, info) or 6 (gymnax 1.x: obs, state, reward, terminated, truncated, info)."""
    import jax

    env, params = gymnax.make("CartPole-v1")
    key = jax.random.PRNGKey(0)
    _, state = env.reset(key, params)
    return len(env.step(key, state, 0, params))


def unpack_mismatch(error: ValueError) -> int | None:
    """The number of values the script unpacked, if `error` is Python's unpacking error
    ("not enough values to unpack (expected 6, got 5)", "too many values to unpack
    (expected 5)"); else None."""
    found = re.search(r"values to unpack \(expected (\d+)", str(error))
    return int(found.group(1)) if found else None


def load_script(path: str) -> types.ModuleType:
    """The copy of `dqn.py`; its unused `wandb` import gets an empty stand-in where wandb is not
    installed, and `jax.tree_map` (removed from newer JAX) is pointed at `jax.tree.map`."""
    import jax

    if not hasattr(jax, "tree_map"):
        jax.tree_map = jax.tree.map
    sys.modules.setdefault("wandb", types.ModuleType("wandb"))
    return _module("purejaxrl_dqn", Path(path))


def trace_train(module: types.ModuleType, config: dict, *, seeds: int) -> dict:
    """Trace `jax.vmap(train)(keys)` without compiling it (where a wrong `step` shows)."""
    import jax

    train = module.make_train(dict(config))  # make_train writes into its config
    jax.eval_shape(jax.vmap(train), jax.random.split(jax.random.PRNGKey(0), seeds))
    return {}


def time_train(module: types.ModuleType, config: dict, *, seeds: int, repeats: int) -> dict:
    """Steps/s of `jax.jit(jax.vmap(train))(keys)`, as the script's `main` runs its seeds."""
    import jax

    train = module.make_train(dict(config))
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    start = time.perf_counter()
    run = jax.jit(jax.vmap(train)).lower(keys).compile()
    compile_seconds = time.perf_counter() - start
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(keys))
        rates.append(config["TOTAL_TIMESTEPS"] * seeds / (time.perf_counter() - start))
    return {"sps": statistics.median(rates), "sps_min": min(rates), "sps_max": max(rates),
            "compile_seconds": compile_seconds}


def run(request: dict) -> dict:
    if request["threads"] == "one":
        _module("npvdqn_threads", THREADS).one_xla_thread()
    try:
        import gymnax
        module = load_script(request["path"])
    except ImportError as error:
        return {"error": "import", "message": str(error)}
    versions = {"jax": _version("jax"), "gymnax": _version("gymnax")}
    try:
        timing = (trace_train(module, request["config"], seeds=request["seeds"])
                  if request["trace_only"] else
                  time_train(module, request["config"], seeds=request["seeds"],
                             repeats=request["repeats"]))
    except ValueError as error:
        expects = unpack_mismatch(error)
        if expects is None:
            raise
        return {"error": "gymnax_step", "expects": expects, "returns": step_values(gymnax),
                **versions}
    return {**timing, **versions}


if __name__ == "__main__":
    print(json.dumps(run(json.loads(sys.argv[1]))))
