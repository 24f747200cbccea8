"""Where a DQN step's time goes, npvdqn beside PureJaxRL, timed: the same CartPole run with its
updates and without them.

    python benchmarks/step_split.py --purejaxrl PATH/dqn.py --python VENV/bin/python
    python benchmarks/step_split.py --purejaxrl PATH/dqn.py --python VENV/bin/python --seeds 10

Each case is the bench's DQN row (`jobs.bench.cases.timed_config`, `--seeds` seeds in one process,
one XLA thread; PureJaxRL's in `purejaxrl_config`'s matched settings, its seeds vmapped in one
process, with one XLA thread or, `--threads default`, XLA's default ones), once as it is and once
with learning starting `steps − 10` steps in (so 10 updates of `steps` instead of
`steps − 1,000`). The second time is the step without its update: acting, the environment,
the replay's add, the records, the loop and the target copy (npvdqn's select, PureJaxRL's
conditional: both every step, learning or not). The difference, per update made, is the
update's own time (sampling, the gradient step, Adam). Every case runs in a fresh
process; `--rounds` rounds, the four cases in turn within each; medians with min and max.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import subprocess
import sys
from typing import Literal

import tyro

from npvdqn.jobs.bench.arithmetic import updates_made
from npvdqn.jobs.bench.cases import timed_config
from npvdqn.jobs.bench.peers import time_purejaxrl

NPVDQN_CHILD = """
import json, sys
from npvdqn.runners.threads import one_xla_thread
one_xla_thread()
from npvdqn.config import Config
from npvdqn.jobs.bench.peers import time_project
config = Config.from_dict(json.loads(sys.argv[1]))
print(json.dumps(time_project(config, repeats=int(sys.argv[2]), workers=1)))
"""


def configs(settings: str, steps: int, seeds: int) -> dict:
    full = timed_config(settings, "cartpole", "dqn", seeds, steps)
    return {"with updates": full,
            "without updates": dataclasses.replace(full, learning_starts=steps - 10)}


def time_npvdqn(config, repeats: int) -> float:
    done = subprocess.run([sys.executable, "-c", NPVDQN_CHILD, json.dumps(config.to_dict()),
                           str(repeats)], stdout=subprocess.PIPE, text=True, check=True)
    return json.loads(done.stdout.splitlines()[-1])["sps"]


def main(purejaxrl: str, python: str = sys.executable, settings: str = "issue",
         steps: int = 20_000, seeds: int = 1, threads: Literal["one", "default"] = "one",
         rounds: int = 3, repeats: int = 3) -> None:
    """Time both libraries' DQN with and without updates (see the module's docstring)."""
    cases = configs(settings, steps, seeds)
    rates: dict[tuple[str, str], list[float]] = {}
    for _ in range(rounds):
        for name, config in cases.items():
            rates.setdefault(("npvdqn", name), []).append(time_npvdqn(config, repeats))
            rates.setdefault(("PureJaxRL", name), []).append(time_purejaxrl(
                purejaxrl, config, seeds=seeds, threads=threads, repeats=repeats,
                python=python)["sps"])
    print(f"{settings} settings, CartPole DQN, {seeds} seed(s) in one process, {steps:,} steps "
          f"a seed, npvdqn one XLA thread, PureJaxRL {threads} XLA threads, median (min-max) of "
          f"{rounds} rounds of {repeats} runs; steps/s of all seeds together, µs per step of "
          "all seeds together (one step of every seed)")
    print("| library | case | steps/s | µs per step |")
    print("| --- | --- | ---: | ---: |")
    for (library, name), values in rates.items():
        us = [1e6 * seeds / v for v in values]
        print(f"| {library} | {name} | {statistics.median(values):,.0f} "
              f"({min(values):,.0f}-{max(values):,.0f}) | {statistics.median(us):.1f} "
              f"({min(us):.1f}-{max(us):.1f}) |")
    full, bare = cases["with updates"], cases["without updates"]
    extra = updates_made(full) - updates_made(bare)
    for library in ("npvdqn", "PureJaxRL"):
        with_us = 1e6 * seeds / statistics.median(rates[(library, "with updates")])
        bare_us = 1e6 * seeds / statistics.median(rates[(library, "without updates")])
        per_update = (with_us - bare_us) * steps / extra
        print(f"{library}: step without its update {bare_us:.1f} µs; an update "
              f"{per_update:.1f} µs ({extra:,} more updates a seed in the run with them; at "
              f"{seeds} seeds one update is one of every seed's)")


if __name__ == "__main__":
    tyro.cli(main)
