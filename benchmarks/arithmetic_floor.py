"""What issue 15's targets ask of the machine's matrix arithmetic, from the useful FLOPs
(`npvdqn.jobs.bench.arithmetic.step_flops`, the network's products only) and a measured matmul rate:

    python benchmarks/arithmetic_floor.py --peak-1 57.9 --peak-all 113.5

`--peak-1` / `--peak-all`: the matmul rates `npvdqn bench` prints (GFLOP/s of the network's
own products in one process, and in one process per core). Prints each target as the
fraction of that rate the training would have to reach with every other cost (environment,
replay, Adam, acting, the runtime's overhead) taken as zero; above 100% a target cannot be met
on that machine with these networks. Measured steps/s to compare against are given as
arguments (defaults: the medians of 3 rounds of 2026-12-14 on the 2-core machine).
"""

from __future__ import annotations

from npvdqn.config import Config
from npvdqn.experiments.presets import EXPERIMENTS
from npvdqn.jobs.bench.arithmetic import step_flops, useful_flops
from npvdqn.jobs.bench.cases import BEDS


def per_step(algo: str) -> float:
    """Useful FLOPs of one CartPole step with an update, the paper's network."""
    config = Config(env="cartpole", algo=algo)
    return step_flops(config, *BEDS["cartpole"])[1]


def main(peak_1: float, peak_all: float, dqn_1seed: float = 13_908.0,
         purejaxrl_1seed: float = 12_406.0, purejaxrl_10seeds: float = 15_873.0) -> None:
    """Args:
        peak_1: Matmul rate in one process, GFLOP/s.
        peak_all: Matmul rate in one process per core, GFLOP/s.
        dqn_1seed: npvdqn DQN, 1 seed, one process, steps/s.
        purejaxrl_1seed: PureJaxRL's DQN, 1 seed, steps/s.
        purejaxrl_10seeds: PureJaxRL's DQN, 10 seeds in one process, steps/s.
    """
    dqn, npv = per_step("dqn"), per_step("npv")
    print(f"useful FLOPs per step with an update: DQN {dqn / 1e6:.2f} M, NPV-DQN "
          f"{npv / 1e6:.2f} M ({npv / dqn:.2f}x)")

    def need(name: str, sps: float, flops: float, peak: float) -> None:
        rate = sps * flops / 1e9
        print(f"{name}: {sps:,.0f} steps/s = {rate:.1f} GFLOP/s = {rate / peak:.0%} of "
              f"{peak:.1f}")

    need("DQN 1 seed at 1.2x PureJaxRL's", 1.2 * purejaxrl_1seed, dqn, peak_1)
    need("NPV-DQN 1 seed at 0.8x npvdqn's DQN", 0.8 * dqn_1seed, npv, peak_1)
    need("NPV-DQN 10 seeds at 2x PureJaxRL's 10 seeds", 2 * purejaxrl_10seeds, npv, peak_all)
    total = 0.0
    for experiment in EXPERIMENTS.values():
        for config in experiment.runs.values():
            total += useful_flops(config, *BEDS[config.env]) * config.seeds
    print(f"npvdqn reproduce (13 runs' training): {total / 1e12:.1f} TFLOP = "
          f"{total / (peak_all * 1e9):.0f} s at {peak_all:.1f} GFLOP/s; in 600 s it needs "
          f"{total / 600 / 1e9:.1f} GFLOP/s = {total / 600 / (peak_all * 1e9):.0%} of it")


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
