"""DQN with 10 seeds in one process against PureJaxRL's 10 vmapped seeds, same rounds: the two
rows of `npvdqn bench` that issue 34 asks about, without the bench's other rows (a bench round
takes some 15 minutes; this one about 2 a setting).

    python benchmarks/dqn_ten_seeds.py --purejaxrl PATH/dqn.py --purejaxrl-python VENV/bin/python \\
        --rounds 5

Each round times, each in a fresh process: npvdqn's DQN row (`npvdqn bench`'s config for the
settings: `jobs.bench.cases.timed_config`, 10 seeds, one process, one XLA thread, as the
bench's row), then PureJaxRL's `dqn.py` with the same settings (`jobs.bench.peers`), once with
one XLA thread and once with the default threads; the ratio uses PureJaxRL's faster one.
`--pythonpath` runs npvdqn's row from another checkout's `src/`; `--before SRC` also times the
row from that `src/` in each round, right before it (an A/B of a change: changed / before).
Prints each round's steps/s and ratios, then the median, min and max of the ratios.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Literal

import tyro

from npvdqn.jobs.bench.cases import timed_config
from npvdqn.jobs.bench.peers import time_purejaxrl
from npvdqn.runners.threads import one_thread_environment

CHILD = ("import json, sys; from npvdqn.jobs.bench.cases import timed_config; "
         "from npvdqn.jobs.bench.peers import time_project; "
         "c = timed_config(sys.argv[1], 'cartpole', 'dqn', 10, int(sys.argv[2])); "
         "print(json.dumps(time_project(c, repeats=int(sys.argv[3]), workers=1)))")


def npvdqn_row(settings: str, steps: int, repeats: int, pythonpath: Path | None) -> float:
    env = one_thread_environment()
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    out = subprocess.run([sys.executable, "-c", CHILD, settings, str(steps), str(repeats)],
                         env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])["sps"]


def main(purejaxrl: Path, purejaxrl_python: Path, rounds: int = 5, steps: int = 20_000,
         repeats: int = 1, settings: tuple[Literal["issue", "study"], ...] = ("issue", "study"),
         pythonpath: Path | None = None, before: Path | None = None) -> None:
    """Time the rows in `rounds` rounds and print the same-round ratios.

    Args:
        purejaxrl: A copy of PureJaxRL's `purejaxrl/dqn.py`.
        purejaxrl_python: The Python of its venv (docs/speed.md).
        rounds: Rounds; each row a fresh process in each.
        steps: Environment steps per seed (a multiple of 10 above 1,000).
        repeats: Timed runs per row and round (the median is kept).
        settings: `issue` (Config's defaults) and/or `study` (the powered study's CartPole).
        pythonpath: Time npvdqn from this `src/` instead of the installed package.
        before: Also time npvdqn from this `src/` (the code before a change), each round.
    """
    for option, path in (("--purejaxrl", purejaxrl), ("--purejaxrl-python", purejaxrl_python)):
        if not path.is_file():
            print(f"dqn_ten_seeds: {option}: {str(path)!r}: not a file", file=sys.stderr)
            sys.exit(2)
    if rounds < 1 or repeats < 1 or steps <= 1_000 or steps % 10:
        print(f"dqn_ten_seeds: --rounds {rounds}, --repeats {repeats}, --steps {steps}: rounds "
              "and repeats >= 1, steps a multiple of 10 above 1,000", file=sys.stderr)
        sys.exit(2)
    ratios = {s: [] for s in settings}
    changed = {s: [] for s in settings}
    for r in range(rounds):
        for s in settings:
            if before is not None:
                old = npvdqn_row(s, steps, repeats, before)
            ours = npvdqn_row(s, steps, repeats, pythonpath)
            if before is not None:
                changed[s].append(ours / old)
                print(f"round {r + 1} {s}: before {old:,.0f} steps/s, changed {ours:,.0f}: "
                      f"{changed[s][-1]:.3f}", flush=True)
            config = timed_config(s, "cartpole", "dqn", 10, steps)
            theirs = {threads: time_purejaxrl(str(purejaxrl), config, seeds=10, threads=threads,
                                              repeats=repeats, python=str(purejaxrl_python))["sps"]
                      for threads in ("one", "default")}
            ratios[s].append(ours / max(theirs.values()))
            print(f"round {r + 1} {s}: npvdqn {ours:,.0f} steps/s; PureJaxRL one thread "
                  f"{theirs['one']:,.0f}, default {theirs['default']:,.0f}; ratio "
                  f"{ratios[s][-1]:.3f}", flush=True)
    for s, values in changed.items():
        if values:
            print(f"{s}: changed / before: median {statistics.median(values):.3f} (min "
                  f"{min(values):.3f}, max {max(values):.3f})")
    for s, values in ratios.items():
        print(f"{s}: npvdqn DQN 10 seeds, 1 process / PureJaxRL 10 seeds at its best: median "
              f"{statistics.median(values):.2f} (min {min(values):.2f}, max {max(values):.2f};"
              f" rounds: {', '.join(f'{v:.2f}' for v in values)})")


if __name__ == "__main__":
    tyro.cli(main)
