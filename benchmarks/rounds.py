"""Summarise saved rounds of `npvdqn bench --json` as `npvdqn bench --rounds N` does:

    python benchmarks/rounds.py r1.json r2.json r3.json

Running the rounds is `npvdqn bench --rounds N` (each round a fresh process); this script is
for rounds saved one by one (`npvdqn bench --json > rK.json`), e.g. on different days. A file
may also hold a whole `--rounds N --json` output, whose rounds are taken one by one. Prints
each row's steps/s and each same-round ratio as the median (min-max) over the rounds.
"""

from __future__ import annotations

import json
from pathlib import Path

from npvdqn.jobs.bench.rounds import summarise_rounds
from npvdqn.jobs.bench.tables import rounds_table


def main(saved: list[Path], /) -> None:
    """Print the rows and ratios of saved rounds, median (min-max) over them.

    Args:
        saved: JSON outputs of `npvdqn bench --json` (one round, or `--rounds N`'s).
    """
    rounds = []
    for path in saved:
        result = json.loads(path.read_text())
        rounds += result["rounds"] if "summary" in result else [result]
    print(rounds_table(summarise_rounds(rounds)))


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
