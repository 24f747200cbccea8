"""How DQN scales with seeds in one program: steps/s and memory per seed for 1, 10, 100 and
1,000 seeds, each count in a fresh process of one XLA thread.

    python benchmarks/scale.py --seeds 1 10 100 1000 --steps 10000

The config is the powered study's CartPole DQN (`jobs.bench.cases.timed_config("study", …)`:
an update every 10 steps on batches of 128, replay 10,000, learning from steps/50), evaluations
as few as Config allows. Per seed count it prints: all seeds' environment steps per second (run
time, compiling apart), the compile seconds, the training state `runners.sizes.estimate`
counts (replay, networks and Adam, environments, outputs), and the process's peak resident
memory (`ru_maxrss`, which includes Python, JAX and XLA's compiled code), each also per seed.
"""

from __future__ import annotations

import json
import subprocess
import sys

import tyro

from npvdqn.runners.threads import one_thread_environment

CHILD = r"""
import json, resource, sys
from npvdqn.jobs.bench.cases import timed_config
from npvdqn.runners.compiled import make_trainer
from npvdqn.runners.sizes import estimate
from npvdqn.jobs.bench.peers import time_project
config = timed_config("study", "cartpole", "dqn", int(sys.argv[1]), int(sys.argv[2]))
state = estimate(config, make_trainer(config))
timing = time_project(config, repeats=1, workers=1)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"sps": timing["sps"], "compile": timing["compile_seconds"],
                  "state_bytes": sum(state.values()), "peak_rss": peak}))
"""


def main(seeds: tuple[int, ...] = (1, 10, 100, 1000), steps: int = 10_000) -> None:
    """Time each seed count in its own process and print the table.

    Args:
        seeds: Seed counts, each trained in one program.
        steps: Environment steps per seed (a multiple of 10 above 1,000).
    """
    if not seeds or min(seeds) < 1 or steps <= 1_000 or steps % 10:
        print(f"scale: --seeds {list(seeds)} --steps {steps}: seed counts >= 1, steps a "
              "multiple of 10 above 1,000", file=sys.stderr)
        sys.exit(2)
    print("| seeds | steps/s (all seeds) | steps/s per seed | compile s | state MB | state MB "
          "per seed | peak RSS MB | peak RSS MB per seed |\n| ---: | ---: | ---: | ---: | ---: "
          "| ---: | ---: | ---: |")
    for count in seeds:
        out = subprocess.run([sys.executable, "-c", CHILD, str(count), str(steps)],
                             env=one_thread_environment(), capture_output=True, text=True)
        if out.returncode:
            print(f"| {count} | failed: {out.stderr.strip().splitlines()[-1]} |||||||",
                  flush=True)
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        mb = 1e6
        print(f"| {count:,} | {r['sps']:,.0f} | {r['sps'] / count:,.0f} | {r['compile']:.1f} | "
              f"{r['state_bytes'] / mb:,.1f} | {r['state_bytes'] / mb / count:.2f} | "
              f"{r['peak_rss'] / mb:,.0f} | {r['peak_rss'] / mb / count:.2f} |", flush=True)


if __name__ == "__main__":
    tyro.cli(main)
