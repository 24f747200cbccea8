"""Benchmark DQN and NPV-DQN on this machine: `python benchmarks/bench.py [--json] [--quick]`.

A thin wrapper of `npvdqn bench` (npvdqn.jobs.bench), kept here so that the benchmark is found
beside the code; both print the same table.
"""

import tyro

from npvdqn.jobs.bench import bench

if __name__ == "__main__":
    tyro.cli(bench)
