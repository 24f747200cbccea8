"""The `npvdqn` command line: one subcommand per job, flags generated from the typed Config.

Bad input (a config field out of range, an existing results folder) is reported in one line
naming the field, the value and what is allowed, with exit code 2 and nothing written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib.util
import signal
import sys
import threading
import typing
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import tyro

from npvdqn.api import resume as resume_run
from npvdqn.api import train as run_training
from npvdqn.config import ALGOS, PRESETS, SHORT_HORIZON_ALGOS, Config
from npvdqn.errors import (
    CheckpointError,
    ConfigError,
    DivergenceError,
    DivergenceWarning,
    Interrupted,
    RunFolderError,
    WorkerLost,
)
from npvdqn.experiments.spec import STAGED_SUITES
from npvdqn.io.checkpoint import run_folder
from npvdqn.io.folders import OutputDirError
from npvdqn.jobs.bench import bench
from npvdqn.jobs.reproduce import ReproduceError, plot, report, reproduce
from npvdqn.jobs.study import study as run_study
from npvdqn.jobs.sweep import sweep
from npvdqn.policy import greedy_episodes, greedy_rollout, load_agent
from npvdqn.util.cache import enable_compilation_cache


def train(config: Annotated[Config, tyro.conf.OmitArgPrefixes], out: Path = Path("runs/train"),
          overwrite: bool = False, quiet: bool = False, tensorboard: Path | None = None,
          resume: Path | None = None, workers: int = 0) -> None:
    """Train DQN or NPV-DQN on a test bed, all seeds in one compiled program.

    Args:
        config: The run's settings (defaults: the paper's).
        out: Results folder (config.json, episodes.csv, evals.csv, train_log.csv, summary.json).
        overwrite: Replace `out` if it exists and is not empty.
        quiet: No progress bar (the summary line is printed either way).
        tensorboard: Also log to TensorBoard in this folder, one run per seed (off by default).
        resume: Continue the stopped run in this folder from its last checkpoint (saved in
            DIR/checkpoint every --checkpoint-every steps and at the end), with the config
            stored there; config flags and --out are refused with it. DIR/checkpoint is
            taken as DIR; a stopped --overwrite run of DIR is the one continued.
        workers: Processes to split the seeds over, one per CPU core (0: one per available
            core for runs of >= 100,000 steps in all, at most one per seed; a resumed run uses
            one; a gymnasium: env runs in this process, so 0 or 1). Results are the same for
            any number.
    """
    while _SHORT_RUN:
        print(_SHORT_RUN.pop(), file=sys.stderr)
    if resume is not None:
        _refuse_flags_with_resume(config, out)
        out = run_folder(resume)  # a checkpoint folder given: its run folder
        result = resume_run(out, progress=not quiet,
                            observers=lambda stored: _loggers(tensorboard, stored))
        config = result.config
    else:
        result = run_training(config, out=out, overwrite=overwrite, progress=not quiet,
                              observers=_loggers(tensorboard, config), workers=workers,
                              checkpoints=True)
    s = result.summary
    print(f"{config.algo} on {config.env}, {config.seeds} seeds x {config.steps:,} steps: "
          f"final greedy return {s['final_eval_return_mean']:.2f}, "
          f"{s['steps_per_second']:,.0f} steps/s (compile {s['compile_seconds']:.1f} s) -> {out}")


def _loggers(tensorboard: Path | None, config: Config | None) -> list:
    """The TensorBoard logger of `config`, if asked for."""
    if tensorboard is None:
        return []
    from npvdqn.io.tensorboard import TensorBoardLogger

    return [TensorBoardLogger(tensorboard, config)]


def _refuse_flags_with_resume(config: Config, out: Path) -> None:
    defaults = Config()
    given = [f.name for f in dataclasses.fields(Config)
             if getattr(config, f.name) != getattr(defaults, f.name)]
    if out != Path("runs/train"):
        given.append("out")
    if given:
        flags = ", ".join("--" + name.replace("_", "-") for name in given)
        raise CheckpointError(f"invalid {flags} with --resume: a resumed run keeps the config "
                              "and folder stored in its checkpoint; drop them")


def evaluate(run: Annotated[Path, tyro.conf.Positional], episodes: int = 10, seed: int = 0,
             seed_index: int = 0) -> None:
    """Play greedy episodes (ε = 0; NPV keeps its selector) of a saved agent; print the returns.

    Args:
        run: A run folder written by `npvdqn train` (or its checkpoint folder).
        episodes: Number of episodes, >= 1.
        seed: Seed of the episodes' resets and selector draws.
        seed_index: Which of the run's seeds plays (0-based).
    """
    if isinstance(episodes, bool) or episodes < 1:
        raise ConfigError("episodes", episodes, "must be an integer >= 1")
    policy = load_agent(run, seed_index=seed_index)
    returns, lengths = greedy_episodes(policy, episodes=episodes, seed=seed)
    config = policy.config
    print(f"{config.algo} on {config.env}, seed {policy.seed} of {run}, greedy, "
          f"episode seed {seed}:")
    for i, (ret, length) in enumerate(zip(returns, lengths, strict=True), start=1):
        print(f"episode {i}: return {ret:.2f} (length {length})")
    print(f"mean return over {episodes} episodes: {returns.mean():.2f}")


def render(run: Annotated[Path, tyro.conf.Positional], out: Path, seed_index: int = 0,
           seed: int = 0) -> None:
    """Draw a saved agent's greedy episode as an animated GIF (gridworld or CartPole).

    Args:
        run: A run folder written by `npvdqn train` (or its checkpoint folder).
        out: The GIF file to write (ends in .gif).
        seed_index: Which of the run's seeds plays (0-based).
        seed: Seed of the episode's reset and selector draws.
    """
    if out.suffix.lower() != ".gif" or out.is_dir():
        raise CheckpointError(f"invalid out={str(out)!r}: give a file name ending in .gif"
                              f"{' (this is a folder)' if out.is_dir() else ''}")
    policy = load_agent(run, seed_index=seed_index)
    if policy.config.env not in ("gridworld", "cartpole"):
        raise CheckpointError(f"invalid run={str(run)!r}: render draws gridworld and cartpole "
                              f"runs, not env={policy.config.env!r}")
    from npvdqn.io.render import render_gif

    rollout = greedy_rollout(policy, seed=seed)
    try:
        frames = render_gif(policy.config, rollout, out)
    except OSError as error:
        raise CheckpointError(f"invalid out={str(out)!r}: cannot write it ({error.strerror}); "
                              "give a file in a folder you can write") from None
    print(f"{policy.config.env} episode of seed {policy.seed}: return "
          f"{float(rollout.episode_return):.2f}, {int(rollout.length)} steps, "
          f"{frames} frames -> {out}")


@functools.wraps(run_study)
def study(*args, **kwargs) -> Path:
    suite = kwargs.get("suite")
    if suite in STAGED_SUITES:
        unused = [f"--{name}" for name in ("agents", "pilot") if kwargs.get(name)]
        if unused:
            raise ConfigError("suite", suite, f"runs its own agents and pilot; drop "
                              f"{' '.join(unused)}")
        return _staged_study(suite)(kwargs["out"], quick=kwargs["quick"],
                                    address=kwargs["address"], overwrite=kwargs["overwrite"],
                                    before_cells=kwargs.get("before_cells", False),
                                    hours=kwargs.get("hours"))
    return run_study(*args, **kwargs)


def _staged_study(suite: str):
    """The job of a staged suite (`spec.STAGED_SUITES`), imported when it runs (SciPy and
    matplotlib with it)."""
    if suite == "powered":
        from npvdqn.jobs.powered import powered_study

        return powered_study
    from npvdqn.jobs.study3 import study3_study

    return study3_study


COMMANDS = {"train": train, "reproduce": reproduce, "plot": plot, "report": report, "sweep": sweep,
            "study": study, "eval": evaluate, "render": render, "bench": bench}


# The packages a command needs beyond the default install, and the extra that brings each.
# (`train --env gymnax:…`, `--tensorboard` and `bench`'s SB3 rows say so where they need it.)
EXTRAS_OF = {"study": (("ray", "sweep"), ("gymnax", "gymnax")), "sweep": (("ray", "sweep"),)}


def _missing_extras(argv: list[str]) -> str | None:
    """One line naming the extras `npvdqn COMMAND` needs that are not installed, or None;
    checked before the command starts, so that it writes nothing."""
    if not argv or {"-h", "--help"} & set(argv):
        return None
    needed = EXTRAS_OF.get(argv[0], ())
    missing = [(module, extra) for module, extra in needed
               if importlib.util.find_spec(module) is None]
    if not missing:
        return None
    modules = " and ".join(module for module, _ in missing)
    extras = ",".join(extra for _, extra in needed)
    return (f"`npvdqn {argv[0]}` needs {modules}, not installed here: "
            f"python -m pip install -e '.[{extras}]' (or pip install 'npvdqn[{extras}]')")


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    if issubclass(category, DivergenceWarning):
        return f"npvdqn: warning: {message}\n"
    return _default_formatwarning(message, category, filename, lineno, line)


_default_formatwarning = warnings.formatwarning


def _flag(argv: list[str], name: str) -> str | None:
    """The value given to `--name` in argv (as `--name V` or `--name=V`), or None."""
    for i, arg in enumerate(argv):
        if arg == name and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(name + "="):
            return arg.split("=", 1)[1]
    return None


def _short_runs_evaluate_at_the_end(argv: list[str]) -> list[str]:
    """`npvdqn train --steps N`, N below the default eval_every and no --eval-every given:
    one evaluation, at the end (said in one line), instead of refusing a first short run."""
    steps = _flag(argv, "--steps") if argv[:1] == ["train"] else None
    if (steps is None or not steps.isdigit() or not 0 < int(steps) < Config.eval_every
            or _flag(argv, "--eval-every") is not None):
        return argv
    _SHORT_RUN.append(f"npvdqn: --steps {int(steps):,} is below the default --eval-every "
                      f"{Config.eval_every:,}: one evaluation, at the end (give --eval-every "
                      "for more)")
    return [*argv, "--eval-every", steps]


_SHORT_RUN: list[str] = []
"""The short-run line, said by `train` once its config is valid (a refused config gets its
one error line alone)."""


def _number_flags(command) -> dict[str, type]:
    """The flags of `command` that take an int or a float (its Config's fields too), by flag."""
    function = command.func if isinstance(command, functools.partial) else command
    try:
        hints = typing.get_type_hints(function)
    except (NameError, TypeError):
        return {}
    if any(hint is Config for hint in hints.values()):
        hints = {**hints, **typing.get_type_hints(Config)}
    flags = {}
    for name, hint in hints.items():
        kinds = set(typing.get_args(hint) or (hint,)) - {type(None)}
        if kinds in ({int}, {float}):
            flags["--" + name.replace("_", "-")] = kinds.pop()
    return flags


def _numbers_the_parser_rejects(argv: list[str], commands: dict) -> None:
    """A number flag whose value is not one of its type (`--steps 1e12`, `--lr abc`): refused
    in one line naming the flag as typed (the parser's own refusal is a box of many lines)."""
    command = commands.get(argv[0]) if argv else None
    for flag, kind in (_number_flags(command) if command else {}).items():
        value = _flag(argv, flag)
        if value is None:
            continue
        try:
            kind(value)
        except ValueError:
            raise ConfigError(flag, value, "must be an integer, written in digits" if kind is int
                              else "must be a number") from None


def _preset(argv: list[str]) -> tuple[list[str], dict]:
    """`npvdqn train --preset NAME`: argv without it, and the commands with train's Config
    defaulting to the preset's fields (flags beside it override them)."""
    name = _flag(argv, "--preset") if argv[:1] == ["train"] else None
    if name is None:
        return argv, COMMANDS
    if name not in PRESETS:
        raise ConfigError("preset", name, f"allowed: {', '.join(PRESETS)}")
    i = next(i for i, arg in enumerate(argv) if arg.startswith("--preset"))
    argv = argv[:i] + argv[i + (1 if "=" in argv[i] else 2):]
    config = dataclasses.replace(Config(), **PRESETS[name])
    return argv, {**COMMANDS, "train": functools.partial(train, config=config)}


def _short_discounts_need_short_heads(argv: list[str]) -> None:
    """`npvdqn train --algo dqn|ppo|pqn --gamma-short G`: refused in one line. `gamma_short`
    has a default, so a Config cannot tell it was given; an algo with one head would silently
    train without the heads the flag names."""
    algo = _flag(argv, "--algo")
    given = _flag(argv, "--gamma-short")
    if argv[:1] == ["train"] and algo in ALGOS and given is not None and (
            algo not in SHORT_HORIZON_ALGOS):
        with_heads = {"dqn": "npv", "ppo": "npv-ppo", "pqn": "npv-pqn"}.get(algo, "npv")
        raise ConfigError("gamma_short", given, f"names short-horizon heads, which algo={algo} "
                          f"has none of: use --algo {with_heads}")


@contextlib.contextmanager
def _sigterm_as_ctrl_c() -> Iterator[list[int]]:
    """SIGTERM (what `timeout` or a cluster's scheduler sends) handled as Ctrl-C for the block:
    a KeyboardInterrupt, so that a run says how to resume and releases its folder's lock; the
    signals caught are listed (the exit code says which). Only the main thread sets handlers."""
    caught: list[int] = []

    def stop(signum, frame):
        caught.append(signum)
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield caught
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand: 0 when it succeeds, 2 for bad input (one line, no traceback), 1 for
    a run that diverged, 130 for Ctrl-C and 143 for SIGTERM (one line saying how to resume)."""
    with _sigterm_as_ctrl_c() as caught:
        code = _main(argv)
    return 128 + signal.SIGTERM if code == 130 and caught else code


def _main(argv: list[str] | None) -> int:
    enable_compilation_cache()
    warnings.formatwarning = _one_line_warning
    _SHORT_RUN.clear()
    argv = _short_runs_evaluate_at_the_end(sys.argv[1:] if argv is None else list(argv))
    missing = _missing_extras(argv)
    if missing:
        print(f"npvdqn: error: {missing}", file=sys.stderr)
        return 2
    try:
        _short_discounts_need_short_heads(argv)
        argv, commands = _preset(argv)
        _numbers_the_parser_rejects(argv, commands)
        tyro.extras.subcommand_cli_from_dict(commands, prog="npvdqn", args=argv)
    except (ConfigError, OutputDirError, ReproduceError, CheckpointError,
            RunFolderError, WorkerLost) as error:
        print(f"npvdqn: error: {error}", file=sys.stderr)
        return 2
    except DivergenceError as error:
        print(f"npvdqn: error: {error}", file=sys.stderr)
        return 1
    except Interrupted as error:
        print(f"npvdqn: {error}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("npvdqn: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
