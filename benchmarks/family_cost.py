"""The family rows of `npvdqn bench` alone: steps/s and share of the measured matmul rate.

    python benchmarks/family_cost.py [--rows "npv c51" "npv qr" ...] [--steps 20000]
        [--repeats 3] [--workers 0] [--matmul-repeats 3]

`npvdqn bench` times the family rows after its beds, its peers and SB3 (an hour on a 2-core
machine); this times only the family rows (`npvdqn.jobs.bench.cases.FAMILY`, every one unless
`--rows` names some): each row's config is the bench's own (gridworld, 10 seeds, Config's
defaults, learning from step 1,000, evaluations off), timed in one process and over `--workers`
processes by the bench's `time_project`, and its useful FLOPs are the bench's `useful_flops`
(C51's atoms and QR's quantiles multiply the last layer's outputs,
`arithmetic.last_layer_outputs`). Each row prints its steps/s (median, min-max of `--repeats`
runs), its compile seconds, its GFLOP/s, its share of the matmul rate measured over as many
processes, and its steps/s relative to `H=2 separate` (NPV-DQN's two heads, the variants'
base) in the same process count. Time it on a quiet machine only.
"""

from __future__ import annotations

import sys

import tyro

from npvdqn.jobs.bench.arithmetic import (
    achieved_gflops,
    format_share,
    matmul_peak,
    share_of_peak,
)
from npvdqn.jobs.bench.cases import FAMILY, timed_config
from npvdqn.jobs.bench.peers import time_project
from npvdqn.runners.parallel import resolve_workers
from npvdqn.runners.threads import one_xla_thread
from npvdqn.util.cache import enable_compilation_cache

BASE = "H=2 separate"


def main(rows: tuple[str, ...] = (), steps: int = 20_000, repeats: int = 3, workers: int = 0,
         matmul_repeats: int = 3) -> None:
    """Time the family rows named in `rows` (all when empty) and `H=2 separate` beside them."""
    unknown = [row for row in rows if row not in FAMILY]
    if unknown:
        print(f"family_cost: invalid rows={unknown[0]!r}: allowed: {', '.join(FAMILY)}",
              file=sys.stderr)
        sys.exit(2)
    names = [BASE, *[row for row in (rows or tuple(FAMILY)) if row != BASE]]
    enable_compilation_cache()
    one_xla_thread()  # the bench's one-process rows run as a one-process `npvdqn train` does
    processes = resolve_workers(workers, 10, 10 * steps)
    counts = (1, workers) if processes > 1 else (1,)
    peaks, base = {}, {}
    print("| row | procs | steps/s, median (min-max) | compile s | GFLOP/s | of peak "
          "| vs H=2 separate |")
    print("|---|---|---|---|---|---|---|")
    for name in names:
        config = timed_config("issue", "gridworld", name, 10, steps)
        for count in counts:
            timing = time_project(config, repeats=repeats, workers=count)
            procs = timing["workers"]
            if procs not in peaks:
                peaks[procs] = matmul_peak("gridworld", config.hidden, batch=config.batch_size,
                                           processes=procs, repetitions=matmul_repeats,
                                           iterations=20_000)["gflops"]
            gflops = achieved_gflops(config, "gridworld", timing["sps"])
            share = share_of_peak(gflops, peaks[procs])
            base.setdefault(procs, timing["sps"])
            print(f"| {name} | {procs} | {timing['sps']:,.0f} ({timing['sps_min']:,.0f}-"
                  f"{timing['sps_max']:,.0f}) | {timing['compile_seconds']:.1f} | "
                  f"{gflops:.2f} | {format_share(share['flops_fraction'], share['share_valid'])}"
                  f" | {timing['sps'] / base[procs]:.2f}x |", flush=True)
    print("matmul rate, gridworld network, batch 32: "
          + ", ".join(f"{procs} process(es) {rate:.1f} GFLOP/s" for procs, rate in peaks.items()))


if __name__ == "__main__":
    tyro.cli(main)
