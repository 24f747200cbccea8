"""Where one training step's work goes, npvdqn's DQN beside PureJaxRL's, from the compiled
programs alone (nothing is timed):

    python benchmarks/profile_step.py [--purejaxrl PATH/TO/dqn.py --python VENV/bin/python]

npvdqn: the period program of the bench's DQN row (`timed_config`: CartPole, 1 seed or
`--seeds`, evaluations off), compiled as `runners.compiled.compile_period` compiles it; its
step's parts are the named scopes of `runners.step.PARTS`. PureJaxRL: `jax.vmap(train)` of its
`dqn.py` in the matched config (`jobs.bench.peers.purejaxrl_config`), built in `--python` by
benchmarks/profile_hlo.py. Both in the bench's two settings: `issue` (an update every step,
batch 32) and `study` (an update every 10 steps, batch 128). Per part: jaxpr equations, HLO
instructions outside fusions, fusions, instructions inside them, while and conditional ops, and
estimated flops and bytes (profile_hlo.py says how each is counted), all of the training scan's
body; then XLA's cost_analysis of each whole program.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import tyro
from profile_hlo import COLUMNS, profile

from npvdqn.jobs.bench.cases import timed_config
from npvdqn.jobs.bench.peers import purejaxrl_config
from npvdqn.runners.base import seed_keys
from npvdqn.runners.compiled import compile_period, init_runners, make_trainer
from npvdqn.runners.threefry import unrolled_threefry

FIELDS = ("jaxpr", "hlo", "fusions", "fused", "while", "conditional", "flops", "bytes")
CHILD = Path(__file__).resolve().with_name("profile_hlo.py")


def npvdqn_profile(settings: str, steps: int, seeds: int = 1) -> dict:
    config = timed_config(settings, "cartpole", "dqn", seeds, steps)
    trainer, keys = make_trainer(config), seed_keys(config)
    runners = init_runners(trainer, keys)
    with unrolled_threefry():
        return profile(trainer.period, (runners, keys, jnp.int32(0)), steps=config.eval_every,
                       storage_rows=config.buffer_size,
                       compiled=compile_period(trainer, runners, keys))


def purejaxrl_profile(settings: str, steps: int, path: str, python: str, seeds: int = 1
                      ) -> dict:
    config = purejaxrl_config(timed_config(settings, "cartpole", "dqn", seeds, steps))
    request = {"path": path, "config": config, "seeds": seeds}
    done = subprocess.run([python, str(CHILD), json.dumps(request)], capture_output=True,
                          text=True, check=True)
    return json.loads(done.stdout.splitlines()[-1])


def table(name: str, result: dict) -> list[str]:
    lines = [f"  {name}: " + " ".join(f"{f:>9}" for f in FIELDS)]
    total = dict.fromkeys(FIELDS, 0)
    for part in COLUMNS:
        row = result["parts"][part]
        total = {f: total[f] + row[f] for f in FIELDS}
        lines.append(f"  {part:>13} " + " ".join(f"{row[f]:>9,}" for f in FIELDS))
    lines.append(f"  {'all':>13} " + " ".join(f"{total[f]:>9,}" for f in FIELDS))
    program = result["program"]
    lines.append(f"  whole program (XLA cost_analysis): {program['flops']:,.0f} flops, "
                 f"{program['bytes_accessed']:,.0f} bytes accessed; training scan "
                 f"{program['trip_count']:,} steps")
    return lines


def main(purejaxrl: str | None = None, python: str = sys.executable,
         settings: tuple[str, ...] = ("issue", "study"), steps: int = 20_000, seeds: int = 1,
         json_out: bool = False) -> None:
    """Profile npvdqn's compiled DQN step, and PureJaxRL's beside it.

    Args:
        purejaxrl: A copy of PureJaxRL's purejaxrl/dqn.py (left out: npvdqn only).
        python: The Python that builds PureJaxRL's program (JAX, gymnax, flashbax, chex).
        settings: The bench's settings to profile (issue, study).
        steps: Environment steps per seed (the scan's length; the body does not depend on it).
        seeds: Seeds of the run (the bench's rows have 1 or 10; the counts are of all of them).
        json_out: Print the counts as JSON.
    """
    results = {s: {"npvdqn": npvdqn_profile(s, steps, seeds)} for s in settings}
    if purejaxrl:
        for s in settings:
            results[s]["purejaxrl"] = purejaxrl_profile(s, steps, purejaxrl, python, seeds)
    if json_out:
        print(json.dumps(results))
        return
    print(f"CartPole DQN, {seeds} seed{'s' * (seeds > 1)}; the training scan's body, per part "
          f"(jax {jax.__version__}; flops and bytes: estimates, both branches of every "
          "conditional counted)")
    for s, programs in results.items():
        print(f"{s}:")
        for name, result in programs.items():
            print("\n".join(table(name, result)))


if __name__ == "__main__":
    tyro.cli(main)
