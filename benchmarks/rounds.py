"""`npvdqn bench` in several rounds, each a fresh process, and the median of the rounds:

    python benchmarks/rounds.py --rounds 3 --purejaxrl PATH/dqn.py   # runs the rounds
    python benchmarks/rounds.py --saved r1.json r2.json r3.json      # summarises saved ones

A round is `npvdqn bench --no-family --repeats 1 --sb3-repeats 0 --json` (with
`--purejaxrl PATH` when given); its same-round ratios are computed inside the round, and the
issue's targets are judged on their median over the rounds. Prints the rows' steps/s as the
median (min-max) over the rounds, with their GFLOP/s and fraction of the measured matmul
peak, then each ratio's median and its value in every round.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path


def run_round(purejaxrl: str | None) -> dict:
    command = [sys.executable, "-m", "npvdqn.cli", "bench", "--no-family", "--repeats", "1",
               "--sb3-repeats", "0", "--json"]
    if purejaxrl:
        command += ["--purejaxrl", purejaxrl]
    out = subprocess.run(command, capture_output=True, text=True, check=True).stdout
    return json.loads(out)


def summarise(rounds: list[dict]) -> None:
    def key(row):
        return row["env"], row["variant"], row["seeds"], row["workers"]

    print(f"{len(rounds)} rounds; matmul rate "
          f"{statistics.median(r['matmul_gflops_1process'] for r in rounds):.1f} GFLOP/s in 1 "
          f"process, {statistics.median(r['matmul_gflops_all_processes'] for r in rounds):.1f} "
          f"in {rounds[0]['processes']} (medians)")
    print("| bed | variant | seeds | procs | steps/s, median (min-max) of rounds | GFLOP/s "
          "| of peak |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for row in rounds[0]["rows"]:
        same = [next(r for r in one["rows"] if key(r) == key(row)) for one in rounds]
        sps = [r["sps"] for r in same]
        middle = sorted(same, key=lambda r: r["sps"])[len(same) // 2]
        print(f"| {row['env']} | {row['variant']} | {row['seeds']} | {row['workers']} | "
              f"{statistics.median(sps):,.0f} ({min(sps):,.0f}-{max(sps):,.0f}) | "
              f"{middle['gflops']:.1f} | {middle['flops_fraction']:.0%} |")
    for seeds in (1, 10):
        sps = [next(r["sps"] for r in one["purejaxrl"] if r["seeds"] == seeds)
               for one in rounds if one.get("purejaxrl")]
        if sps:
            print(f"| cartpole | PureJaxRL DQN | {seeds} | 1 | {statistics.median(sps):,.0f} "
                  f"({min(sps):,.0f}-{max(sps):,.0f}) | - | - |")
    for name in rounds[0]["ratios"]:
        values = [one["ratios"][name] for one in rounds if name in one["ratios"]]
        print(f"same-round ratio {name}: median {statistics.median(values):.2f} "
              f"(rounds: {', '.join(f'{v:.2f}' for v in values)})")


def main(rounds: int = 3, purejaxrl: str | None = None, saved: list[Path] | None = None
         ) -> None:
    """Args:
        rounds: Rounds to run (ignored with --saved).
        purejaxrl: Path of a copy of PureJaxRL's dqn.py, passed to every round.
        saved: JSON outputs of earlier rounds to summarise instead of running new ones.
    """
    results = ([json.loads(path.read_text()) for path in saved] if saved else
               [run_round(purejaxrl) for _ in range(rounds)])
    summarise(results)


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
