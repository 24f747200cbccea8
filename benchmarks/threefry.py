"""The period program with JAX's Threefry lowering on CPU against the straight-line one
(`npvdqn.runners.threefry`), one process, one XLA thread:

    python benchmarks/threefry.py [--steps 4000] [--repeats 5] [--rounds 2]

Each round starts one fresh process per lowering; a process times the cases of
`threads.py` (CartPole: DQN and NPV-DQN, 1 and 10 seeds; one warm-up period, then `repeats`
periods of `steps` environment steps, the cases interleaved). Prints steps/s as
median (min-max) per case, and checks that both lowerings end with the same parameters.
"""

from __future__ import annotations

import contextlib
import json

from threads import describe, in_fresh_process, time_cases  # benchmarks/threads.py's cases


def child(lowering: str, steps: int, repeats: int) -> None:
    from npvdqn.runners import compiled
    from npvdqn.runners.threads import one_xla_thread

    assert one_xla_thread()
    if lowering == "JAX's":
        compiled.unrolled_threefry = lambda: contextlib.nullcontext(False)
    print(json.dumps(time_cases(steps, repeats)))


def main(steps: int = 4_000, repeats: int = 5, rounds: int = 2) -> None:
    sums = {}
    for round_index in range(1, rounds + 1):
        for lowering in ("JAX's", "straight-line"):
            rates, sums[lowering] = in_fresh_process("threefry", lowering, steps, repeats)
            print(f"round {round_index}, {lowering} Threefry: {describe(rates)}")
    same = sums["JAX's"] == sums["straight-line"]
    print("final parameters", "identical" if same else f"DIFFER: {sums}")


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
