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
import statistics
import subprocess
import sys

from threads import time_cases  # the same cases and timing as benchmarks/threads.py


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
            code = (f"import sys; sys.path.insert(0, {sys.path[0]!r}); from threefry import "
                    f"child; child({lowering!r}, {steps}, {repeats})")
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                 check=True).stdout
            rates, sums[lowering] = json.loads(out.splitlines()[-1])
            cells = [f"{name} {statistics.median(r):,.0f} ({min(r):,.0f}-{max(r):,.0f})"
                     for name, r in rates.items()]
            print(f"round {round_index}, {lowering} Threefry: " + "; ".join(cells))
    same = sums["JAX's"] == sums["straight-line"]
    print("final parameters", "identical" if same else f"DIFFER: {sums}")


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
