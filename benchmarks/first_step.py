"""Seconds from the command to the first training step, with a cold compilation cache:

    python benchmarks/first_step.py [--rounds 2]

Each measurement is a fresh interpreter that notes the time on its first line, then does what
`npvdqn train --env cartpole --algo npv --steps 100000 --eval-every 1000 --out DIR` does
(import the CLI with JAX and the package, then `npvdqn.api.train` as the CLI calls it: the run
folder checked and staged, the runner built, its programs compiled — in one process, or in
one worker per core), with NPVDQN_JAX_CACHE=off. An observer notes when the first evaluation
period (1,000 steps) ends and when the second does, and stops the run; the first training
step came one period's time (the second's) before the first period's end.
Prints those seconds for one process and for the default workers.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = """
import time
t0 = time.perf_counter()
import json, tempfile
import npvdqn.cli  # noqa: F401  (everything the command imports)
from npvdqn.api import train
from npvdqn.config import Config
ends = []
config = Config(env="cartpole", algo="npv", steps=100_000, eval_every=1_000)
class Stop(Exception):
    pass
def observe(done, output, runners):
    ends.append(time.perf_counter())
    if len(ends) == 2:
        raise Stop
try:
    with tempfile.TemporaryDirectory() as folder:
        train(config, out=folder + "/run", overwrite=True, observers=[observe],
              workers={workers}, checkpoints=True)
except Stop:
    pass
first, second = ends[0] - t0, ends[1] - ends[0]
print(json.dumps({{"first_step": first - second, "period": second}}))
"""


def measure(workers: int) -> dict:
    env = {**os.environ, "NPVDQN_JAX_CACHE": "off"}
    out = subprocess.run([sys.executable, "-c", PROBE.format(workers=workers)], env=env,
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out.splitlines()[-1])


def main(rounds: int = 2) -> None:
    for round_index in range(1, rounds + 1):
        for workers, name in ((1, "one process"), (0, "default workers")):
            times = measure(workers)
            print(f"round {round_index}, {name}: first training step after "
                  f"{times['first_step']:.1f} s (a 1,000-step period: {times['period']:.2f} s)")


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
