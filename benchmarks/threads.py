"""One process, XLA's default threads against one XLA thread (`npvdqn.runners.threads`):

    python benchmarks/threads.py [--steps 2000] [--repeats 5] [--rounds 2]

Each round starts one fresh process per setting (the thread count is fixed when JAX starts
its backend); a process compiles the period program of each case (CartPole: DQN and NPV-DQN,
1 and 10 seeds), runs one period to warm up, then times `repeats` periods of `steps`
environment steps, the cases interleaved. Prints steps/s as median (min-max) per case.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time

# Config's default is 10 seeds: the 1-seed cases say so (before 2026-12-14 they did not, and
# what this benchmark printed as "1 seed" was 10 seeds).
CASES = {"dqn 1 seed": dict(algo="dqn", seeds=1), "npv 1 seed": dict(algo="npv", seeds=1),
         "dqn 10 seeds": dict(algo="dqn", seeds=10), "npv 10 seeds": dict(algo="npv", seeds=10)}


def time_cases(steps: int, repeats: int) -> tuple[dict, dict]:
    """Steps/s of each case's timed periods, and the sum of each case's final parameters
    (to check that two settings computed the same run). Also used by threefry.py."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from npvdqn.config import Config
    from npvdqn.runners.base import seed_keys
    from npvdqn.runners.compiled import compile_period, init_runners, make_trainer

    programs = {}
    for name, fields in CASES.items():
        config = Config(env="cartpole", steps=steps * (repeats + 1), eval_every=steps,
                        learning_starts=1_000, **fields)
        keys, trainer = seed_keys(config), make_trainer(config)
        runners = init_runners(trainer, keys)
        period = compile_period(trainer, runners, keys)
        runners, output = period(runners, keys, jnp.int32(0))  # warm-up
        jax.block_until_ready(output)
        programs[name] = [period, runners, keys, config.seeds]
    rates = {name: [] for name in programs}
    for index in range(1, repeats + 1):
        for name, program in programs.items():
            period, runners, keys, seeds = program
            start = time.perf_counter()
            program[1], output = period(runners, keys, jnp.int32(index))
            jax.block_until_ready(output)
            rates[name].append(steps * seeds / (time.perf_counter() - start))
    sums = {name: float(sum(np.asarray(leaf, np.float64).sum()
                            for leaf in jax.tree.leaves(program[1].learner.agent.params)))
            for name, program in programs.items()}
    return rates, sums


def in_fresh_process(module: str, setting: str, steps: int, repeats: int) -> tuple[dict, dict]:
    """`time_cases` under `module.child(setting, …)` in a fresh interpreter (the settings act
    when JAX starts or lowers, so each needs its own process): (rates, parameter sums). Also
    used by threefry.py."""
    code = (f"import sys; sys.path.insert(0, {sys.path[0]!r}); from {module} import child; "
            f"child({setting!r}, {steps}, {repeats})")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    rates, sums = json.loads(out.splitlines()[-1])
    return rates, sums


def describe(rates: dict) -> str:
    """Each case's steps/s as median (min-max)."""
    return "; ".join(f"{name} {statistics.median(r):,.0f} ({min(r):,.0f}-{max(r):,.0f})"
                     for name, r in rates.items())


def child(setting: str, steps: int, repeats: int) -> None:
    if setting == "one thread":
        from npvdqn.runners.threads import one_xla_thread

        assert one_xla_thread()
    print(json.dumps(time_cases(steps, repeats)))


def main(steps: int = 2_000, repeats: int = 5, rounds: int = 2) -> None:
    for round_index in range(1, rounds + 1):
        for setting in ("default threads", "one thread"):
            rates, _ = in_fresh_process("threads", setting, steps, repeats)
            print(f"round {round_index}, {setting}: {describe(rates)}")


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
