"""Per-cell time of the study's minatar suite on this machine, measured, not run in full.

    python benchmarks/minatar_cells.py [OUT.json]

Each game's `dqn` and `heads3` cells (the cheapest and the costliest agents) train 10,000 steps
with the study's 10 seeds in one process; the cell's time is extrapolated to its 1,000,000 steps
as compile + steps x seeds / (steps/s).
"""

import dataclasses
import json
import sys

from npvdqn.api import train
from npvdqn.jobs.study import plan


def main() -> None:
    rows = []
    for cell in plan("minatar", ("dqn", "heads3")):
        full = cell.config
        short = dataclasses.replace(full, steps=10_000, eval_every=10_000, log_every=500)
        summary = train(short, workers=1).summary
        rate = summary["steps_per_second"]
        seconds = summary["compile_seconds"] + full.steps * full.seeds / rate
        rows.append({"cell": cell.label, "steps_per_second": rate,
                     "compile_seconds": summary["compile_seconds"], "cell_hours": seconds / 3600})
        print(json.dumps(rows[-1]), flush=True)
    if len(sys.argv) > 1:
        with open(sys.argv[1], "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
