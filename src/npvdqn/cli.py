"""The `npvdqn` command line: one subcommand per job, flags generated from the typed Config.

Bad input (a config field out of range, an existing results folder) is reported in one line
naming the field, the value and what is allowed, with exit code 2 and nothing written.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import tyro

from npvdqn.config import Config, ConfigError
from npvdqn.reproduce import ReproduceError, plot, report, reproduce
from npvdqn.results import OutputDirError


def train(config: Annotated[Config, tyro.conf.OmitArgPrefixes], out: Path = Path("runs/train"),
          overwrite: bool = False, quiet: bool = False) -> None:
    """Train DQN or NPV-DQN on a test bed, all seeds in one compiled program.

    Args:
        config: The run's settings (defaults: the paper's).
        out: Results folder (config.json, episodes.csv, evals.csv, train_log.csv, summary.json).
        overwrite: Replace `out` if it exists and is not empty.
        quiet: No progress bar.
    """
    from npvdqn.api import train as run_training

    result = run_training(config, out=out, overwrite=overwrite, progress=not quiet)
    s = result.summary
    print(f"{config.algo} on {config.env}, {config.seeds} seeds x {config.steps:,} steps: "
          f"final greedy return {s['final_eval_return_mean']:.2f}, "
          f"{s['steps_per_second']:,.0f} steps/s (compile {s['compile_seconds']:.1f} s) -> {out}")


COMMANDS = {"train": train, "reproduce": reproduce, "plot": plot, "report": report}


def main(argv: list[str] | None = None) -> int:
    from npvdqn.api import enable_compilation_cache

    enable_compilation_cache()
    try:
        tyro.extras.subcommand_cli_from_dict(COMMANDS, prog="npvdqn", args=argv)
    except (ConfigError, OutputDirError, ReproduceError) as error:
        print(f"npvdqn: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
