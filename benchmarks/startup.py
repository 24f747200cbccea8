"""Where a run's start-up goes: the seconds from a fresh process's start to its first trained
period, by phase, for npvdqn's members in the time-to-target settings (time_to_target.py):

    python benchmarks/startup.py --rounds 3

Each round runs one fresh process of one XLA thread per system; the process times, from its own
start: importing JAX, importing npvdqn, building the run's pure functions, compiling the seeds'
starting-state program with XLA's default options and with `compiled.INIT_COMPILER_OPTIONS`
(one after the other, the order swapped every round; the state of each compared byte for byte),
running it, compiling the period program and running its first period. Prints each round's line
and the medians.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

START = time.perf_counter()

from pathlib import Path  # noqa: E402

import tyro  # noqa: E402

HERE = Path(__file__).resolve().parent
SYSTEMS = ("npvdqn-dqn", "npvdqn-npv", "npvdqn-pqn", "npvdqn-npv-pqn")
PHASES = ("import jax", "import npvdqn", "build", "init compile (default)",
          "init compile (level 1)", "init run", "period compile", "first period")


def child(system: str, swap: bool) -> dict:
    """One process's phases (seconds) and whether both init programs gave the same bytes."""
    seconds, last = {}, START

    def mark(name: str) -> None:
        nonlocal last
        now = time.perf_counter()
        seconds[name], last = now - last, now

    import jax
    import jax.numpy as jnp
    mark("import jax")
    import npvdqn  # noqa: F401
    from npvdqn.runners import compiled
    from npvdqn.runners.base import seed_keys
    from npvdqn.runners.threefry import unrolled_threefry
    mark("import npvdqn")
    sys.path.insert(0, str(HERE))
    from time_to_target import npvdqn_config

    config = npvdqn_config(system, "CartPole-v1", seeds=1, steps=None, eval_episodes=30)
    trainer, keys = compiled.make_trainer(config), seed_keys(config)
    with unrolled_threefry():
        lowered = jax.jit(trainer.init).lower(keys)
    mark("build")
    options = {"init compile (default)": {},
               "init compile (level 1)": compiled.INIT_COMPILER_OPTIONS}
    programs = {}
    for name in sorted(options, reverse=swap):
        programs[name] = lowered.compile(compiler_options=options[name])
        mark(name)
    runners = jax.block_until_ready(programs["init compile (level 1)"](keys))
    mark("init run")
    period = compiled.compile_period(trainer, runners, keys)
    mark("period compile")
    jax.block_until_ready(period(runners, keys, jnp.int32(0)))
    mark("first period")
    import numpy as np

    def leaves(tree):
        return [np.asarray(_data(x)) for x in jax.tree.leaves(tree)]

    by_default = leaves(programs["init compile (default)"](keys))
    same = all(np.array_equal(a, b) for a, b in
               zip(by_default, leaves(programs["init compile (level 1)"](keys)), strict=True))
    return {"seconds": seconds, "same_bytes": same}


def _data(x):
    import jax
    import jax.numpy as jnp

    return jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x


def main(rounds: int = 3, systems: tuple[str, ...] = SYSTEMS) -> None:
    """Time the phases of each system's start-up in fresh processes.

    Args:
        rounds: Fresh processes per system.
        systems: Of time_to_target.py's npvdqn systems.
    """
    from npvdqn.runners.threads import with_one_thread_flags

    env = {**os.environ, "XLA_FLAGS": with_one_thread_flags("")}
    found = {s: [] for s in systems}
    for r in range(rounds):
        for system in systems:
            done = subprocess.run([sys.executable, __file__, "--child", system, str(r % 2)],
                                  capture_output=True, text=True, env=env, check=True)
            record = json.loads(done.stdout.strip().splitlines()[-1])
            found[system].append(record)
            shown = ", ".join(f"{k} {v:.2f}" for k, v in record["seconds"].items())
            print(f"round {r + 1}, {system}: {shown}; same bytes {record['same_bytes']}",
                  flush=True)
    print("| system | " + " | ".join(PHASES) + " |\n|---|" + "---:|" * len(PHASES))
    for system, records in found.items():
        cells = [f"{statistics.median(r['seconds'][p] for r in records):.2f}" for p in PHASES]
        print(f"| {system} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        print(json.dumps(child(sys.argv[2], swap=sys.argv[3] == "1")))
    else:
        tyro.cli(main)
