"""`npvdqn bench`: the project's DQN and NPV-DQN against the machine's limits, PureJaxRL and SB3.

One round measures environment steps per second (all seeds together, compile time apart, the
median of `repeats` runs) of:

- npvdqn's DQN and NPV-DQN (separate networks and shared trunk) on both test beds, 1 and 10
  seeds, each in one process and its 10 seeds also over one process per core, in the issue's
  settings (`issue`: Config's defaults, one update per step, batch 32, learning from step
  1,000), and DQN and the study's NPV-DQN on CartPole in the second study's settings (`study`:
  `presets.powered_config`, an update every 10 steps on batches of 128);
- PureJaxRL's DQN from a copy of its `dqn.py` (`--purejaxrl PATH`) in the same two settings,
  each case a fresh process (`bench/purejaxrl.py`) under `--purejaxrl-python`, once with one
  XLA thread and once with XLA's default thread per core; the faster is the one compared;
- Stable-Baselines3's DQN (the `bench` extra) with every setting of the issue's DQN config
  (`sb3_kwargs`) and one torch thread;
- the matrix-multiply rate of each row's own products (a compiled loop of one minibatch's
  forward and backward pass), the median of `matmul_repeats` fresh processes started with the
  row's XLA thread flags, and the share of it the row's useful arithmetic reaches; a share
  above 100% means the rate was mismeasured, and is printed as broken, not as a share.

npvdqn's timed runs evaluate as little as Config allows (`evaluations_off`: one greedy
episode per seed, at the end; PureJaxRL and SB3 evaluate nothing). Ratios are taken between
rows of one round; `--rounds N` runs N rounds, each a fresh process, and gives each ratio's
median, min and max over them.

The harness, by what it does: `cases` (what is timed), `arithmetic` (products, FLOPs, the
matmul rate), `peers` (timing npvdqn, PureJaxRL and SB3), `rounds` (a round, rounds in fresh
processes, their summary), `tables` (what is printed).
"""

from __future__ import annotations

import json as json_lib
import sys

from npvdqn.jobs.bench.cases import plan_cases, timed_config
from npvdqn.jobs.bench.peers import check_purejaxrl
from npvdqn.jobs.bench.rounds import check_options, fresh_rounds, one_round, summarise_rounds
from npvdqn.jobs.bench.tables import round_table, rounds_table


def bench(json: bool = False, quick: bool = False, steps: int = 20_000, repeats: int = 3,
          workers: int = 0, sb3_repeats: int = 1, family: bool = True, study: bool = True,
          purejaxrl: str | None = None, purejaxrl_python: str | None = None, rounds: int = 1,
          matmul_repeats: int = 5) -> dict:
    """Benchmark DQN and NPV-DQN against the machine's matmul rate, PureJaxRL and SB3.

    Every case runs in one process, and its 10-seed runs also over `workers` processes.

    Args:
        json: Print one JSON object instead of the table.
        quick: A smoke test: CartPole, 10 seeds, 2,000 steps, one repeat, no SB3.
        steps: Environment steps per seed of each timed run: a multiple of 10 above 1,000
            (the issue settings learn from step 1,000).
        repeats: Timed runs of each case; the median is reported.
        workers: Processes for the 10-seed runs (0: one per CPU core); 1-seed runs use one.
        sb3_repeats: Timed runs of Stable-Baselines3 (0: none).
        family: Also time the DQN family on the gridworld, 10 seeds: H = 1, 2, 3, 5 heads in
            both layouts, prioritized replay, 3-step returns, dueling heads, C51, QR-DQN,
            noisy layers, Rainbow and the growing discount on NPV-DQN's two heads.
        study: Also time DQN and the study's NPV-DQN on CartPole in the second study's
            settings (an update every 10 steps, batch 128), and PureJaxRL in them.
        purejaxrl: Path of a copy of PureJaxRL's `purejaxrl/dqn.py`: also time its DQN, 1 and
            10 seeds, with one XLA thread and with the default threads, a fresh process each.
        purejaxrl_python: The Python that runs it (default: this one), from a venv with JAX
            and the gymnax, flashbax and chex the script was written for.
        rounds: Rounds, each a fresh process; ratios as median, min and max over them.
        matmul_repeats: Fresh-process measurements of each matmul rate; the median is used.
    """
    check_options(steps=steps, rounds=rounds, repeats=repeats, sb3_repeats=sb3_repeats,
                  matmul_repeats=matmul_repeats, purejaxrl=purejaxrl,
                  purejaxrl_python=purejaxrl_python)
    if quick:
        steps, repeats, workers, sb3_repeats, matmul_repeats = 2_000, 1, 1, 0, 1
    plan_cases(steps=steps, quick=quick, family=family, study=study, workers=workers)
    if purejaxrl:
        check_purejaxrl(purejaxrl, timed_config("issue", "cartpole", "dqn", 1, steps),
                        python=purejaxrl_python or sys.executable)
    options = dict(steps=steps, repeats=repeats, workers=workers, sb3_repeats=sb3_repeats,
                   family=family, study=study, quick=quick, matmul_repeats=matmul_repeats,
                   purejaxrl=purejaxrl, purejaxrl_python=purejaxrl_python)
    if rounds == 1:
        result = one_round(**options)
        print(json_lib.dumps(result) if json else round_table(result))
        return result
    results = fresh_rounds(rounds, options)
    result = {"rounds": results, "summary": summarise_rounds(results)}
    print(json_lib.dumps(result) if json else rounds_table(result["summary"]))
    return result
