"""Time PureJaxRL's DQN alone, as `npvdqn bench --purejaxrl PATH` times it:

    python benchmarks/purejaxrl_dqn.py PATH/TO/purejaxrl/dqn.py [--python VENV/bin/python]

PureJaxRL (github.com/luchris429/purejaxrl) is not a dependency and none of its code is in
this repository; its `dqn.py` needs gymnax, flashbax and chex in the Python that runs it
(`--python`, default this one), with the gymnax it was written for (its step's five values:
gymnax 0.0.x; six: gymnax >= 1.0, which cannot share a venv with npvdqn). CartPole-v1,
20,000 steps per seed, one environment per seed, seeds batched by `jax.vmap`, in the issue's
settings and the study's, each case a fresh process with one XLA thread and with the default
threads; `*` marks the faster of the two.
"""

from __future__ import annotations

import json
import sys

import tyro

from npvdqn.jobs.bench.cases import timed_config
from npvdqn.jobs.bench.peers import time_purejaxrl_cases


def main(path: str, /, python: str = sys.executable, seeds: tuple[int, ...] = (1, 10),
         steps: int = 20_000, repeats: int = 3, json_out: bool = False) -> None:
    """Time PureJaxRL's DQN from the copy at `path`.

    Args:
        path: A copy of PureJaxRL's purejaxrl/dqn.py.
        python: The Python that runs it (JAX, gymnax, flashbax, chex).
        seeds: Seed counts to time.
        steps: Environment steps per seed.
        repeats: Timed runs of each case; the median is reported.
        json_out: Print the rows as JSON.
    """
    configs = {settings: timed_config(settings, "cartpole", "dqn", 1, steps)
               for settings in ("issue", "study")}
    rows = time_purejaxrl_cases(path, configs, repeats=repeats, python=python,
                                seed_counts=seeds)
    if json_out:
        print(json.dumps(rows))
        return
    print(f"PureJaxRL DQN, CartPole-v1, {steps:,} steps per seed, median of {repeats} "
          f"(jax {rows[0]['jax']}, gymnax {rows[0]['gymnax']})")
    for row in rows:
        print(f"{row['settings']}, {row['seeds']} seeds, XLA threads {row['threads']}: "
              f"{row['sps']:,.0f} steps/s ({row['sps_min']:,.0f}-{row['sps_max']:,.0f}), "
              f"compile {row['compile_seconds']:.1f} s{' *' if row['best'] else ''}")


if __name__ == "__main__":
    tyro.cli(main)
