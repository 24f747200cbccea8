"""Time to a trained agent: seconds from a process's start (imports and compiling included)
until the mean greedy return of its evaluation first reaches the environment's target, for
npvdqn's members and for the peers, each with its own published settings (issue 34):

    python benchmarks/time_to_target.py --rounds 5 --out docs/time_to_target.md

For each environment (CartPole-v1: 475; Acrobot-v1: −100), system and seed count (1 and 10),
every round starts one fresh process per thread setting (one XLA thread, or XLA's default;
for npvdqn's 10 seeds also its default worker processes; for SB3 one torch thread or
torch's default), keeps the faster, and reports medians over the rounds with min–max. A
process prints a line per seed at each evaluation (its wall clock, env steps, mean greedy
return); this process measures from just before it started the child and stops it once
every seed has reached the target (SB3, whose seeds train one after another, stops each
seed at its target and starts the next). A seed's time and steps are those of its first
evaluation at or above the target; a run's are those of its last seed to get there (the
time to have all its trained agents), with the share of seeds that got there within the
system's budget. Every system evaluates `EVALS` times over its budget (purejaxql's own
TEST_INTERVAL, 5%), npvdqn, PureJaxRL and SB3 with `--eval-episodes` greedy episodes,
purejaxql with its own test (128 greedy environments).

The systems and where their settings come from:
- npvdqn DQN and NPV-DQN: the powered study's frozen settings (`presets.powered_config` with
  the environment's chosen settings in results/study2/tuning.json; 200,000 steps), the
  study's 30 evaluation episodes, `EVALS` evaluations instead of its 10.
- npvdqn `--algo pqn` and `--algo npv-pqn` (γ' 0.7): their defaults (purejaxql's
  `pqn_cartpole.yaml`), 491,520 steps (240 updates of 32 × 64, so that an evaluation every
  12 updates falls where purejaxql's test does).
- purejaxql's PQN, PureJaxRL's DQN (CartPole only: `dqn.py` publishes no other settings)
  and SB3's DQN (rl-baselines3-zoo's dqn.yml): see `time_to_target_peers.py`, the child
  each of them runs in its own Python.

Breakout-MinAtar is left out: PQN's published MinAtar settings train 10^7 steps of 128
environments, hours a run on a 2-core CPU, and a target needs published curves of every
peer on the same game, which PureJaxRL's DQN and the zoo's DQN do not have.

`--envs`, `--systems`, `--seeds` and `--threads` pick the rows and processes; `--target`
and `--steps` replace every target and budget, to check the script on tiny settings (e.g.
`--envs CartPole-v1 --seeds 1 --rounds 1 --target 30 --steps 40960`). `--fix-threads` runs,
from round 2 on, only the setting that was the faster in round 1 (per environment, system
and seed count), which halves the rounds' cost.

Writes the markdown table to `--out` and the rounds' records beside it (.json), the record
after every process (with its start time, the load average before it and the commit). The
same command goes on from the record: a process it holds is not run again, so the rounds can
be spread over several sittings, each stopped at any point (Ctrl-C, SIGTERM or SIGKILL: the
child process is stopped with it and the record keeps every finished process). Only
`--eval-episodes`, `--target` and `--steps` must be the record's; a record of other values, or
a damaged one, is refused in one line.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from npvdqn.io.checkpoint import write_atomic
from npvdqn.io.provenance import git_commit
from npvdqn.runners.threads import ONE_THREAD_XLA_FLAGS

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
PEER_CHILD = HERE / "time_to_target_peers.py"

EVALS = 20
THREADS = ("one", "default")
TARGETS = {"CartPole-v1": 475.0, "Acrobot-v1": -100.0}
STUDY_ENVS = {"CartPole-v1": "cartpole", "Acrobot-v1": "acrobot"}  # the powered study's names
PQN_STEPS, PQN_BATCH = 491_520, 32 * 64
SB3_STEPS = {"CartPole-v1": 50_000, "Acrobot-v1": 100_000}  # the zoo's n_timesteps
PEER_STEPS = 500_000  # pqn_cartpole.yaml's and dqn.py main()'s TOTAL_TIMESTEPS

SYSTEMS = ("npvdqn-dqn", "npvdqn-npv", "npvdqn-pqn", "npvdqn-npv-pqn", "purejaxql-pqn",
           "purejaxrl-dqn", "sb3-dqn")
SETTINGS = {
    "npvdqn-dqn": "powered study's frozen DQN settings",
    "npvdqn-npv": "powered study's NPV-DQN (intent, gap, γ' 0.7, shared)",
    "npvdqn-pqn": "`--algo pqn` defaults (pqn_cartpole.yaml)",
    "npvdqn-npv-pqn": "`--algo npv-pqn` defaults, γ' 0.7",
    "purejaxql-pqn": "pqn_gymnax.py, pqn_cartpole.yaml",
    "purejaxrl-dqn": "dqn.py, its main() config",
    "sb3-dqn": "rl-baselines3-zoo dqn.yml",
}


class OptionError(Exception):
    """A bad option: its name, its value and what is allowed (one line, exit code 2)."""

    def __init__(self, name: str, value: object, allowed: str):
        super().__init__(f"invalid --{name.replace('_', '-')}={value!r}: {allowed}")


# ---- the pure part: first crossings and their summaries ----

def first_crossing(curve: Sequence[tuple[float, int, float]], target: float
                   ) -> tuple[float, int] | None:
    """(seconds, steps) of the first evaluation whose return is at least `target`, in a
    seed's curve of (seconds, steps, return) in the order evaluated; None if none is."""
    return next(((seconds, steps) for seconds, steps, value in curve if value >= target), None)


def run_outcome(curves: dict[int, list], seeds: int, target: float) -> dict:
    """A run of `seeds` seeds (`curves`: seed → its curve; a seed with no evaluation counts
    as not reached): the share of seeds that reached `target`, and the seconds and steps of
    the last of them to reach it (None where none did)."""
    crossings = [first_crossing(curves.get(seed, []), target) for seed in range(seeds)]
    reached = [c for c in crossings if c is not None]
    last = max(reached) if reached else None
    return {"share": len(reached) / seeds, "seconds": last and last[0],
            "steps": last and last[1]}


def faster(outcomes: Sequence[dict]) -> dict:
    """The outcome of the faster process: more seeds reached first, then the fewer seconds
    (a process that reached no target: the fewer seconds in all)."""
    return min(outcomes, key=lambda o: (-o["share"], o["seconds"] if o["seconds"] is not None
                                        else o["total_seconds"]))


def spread(values: Sequence[float]) -> dict | None:
    """Median, min and max; None for no values."""
    if not values:
        return None
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def summarise(kept: Sequence[dict]) -> dict:
    """One row over the rounds' kept outcomes: seconds and steps over the rounds that reached
    the target with every seed that got there, and the share of seeds (median)."""
    reached = [o for o in kept if o["seconds"] is not None]
    return {"seconds": spread([o["seconds"] for o in reached]),
            "steps": spread([o["steps"] for o in reached]),
            "share": statistics.median(o["share"] for o in kept), "rounds": len(kept),
            "rounds_reached": len(reached),
            "kept": [o["variant"] for o in kept]}


def markdown(rows: Sequence[dict]) -> str:
    lines = ["| env | system | settings | seeds | seconds to target, median (min–max) | "
             "env steps to target, median | seeds reaching it | kept (per round) |",
             "| --- | --- | --- | ---: | --- | ---: | --- | --- |"]
    for row in rows:
        if row.get("missing"):
            lines.append(f"| {row['env']} | {row['system']} | {row['settings']} | "
                         f"{row['seeds']} | {row['missing']} | | | |")
            continue
        s, n = row["seconds"], row["steps"]
        seconds = (f"{s['median']:.1f} ({s['min']:.1f}–{s['max']:.1f})" if s else
                   "not reached")
        if s and row["rounds_reached"] < row["rounds"]:
            seconds += f", {row['rounds_reached']} of {row['rounds']} rounds"
        steps = f"{n['median']:,.0f}" if n else "–"
        lines.append(f"| {row['env']} (target {row['target']:g}) | {row['system']} | "
                     f"{row['settings']}, {row['budget']:,} steps | {row['seeds']} | "
                     f"{seconds} | {steps} | {row['share']:.0%} | {', '.join(row['kept'])} |")
    return "\n".join(lines)


# ---- the processes ----

def npvdqn_config(system: str, env: str, *, seeds: int, steps: int | None,
                  eval_episodes: int):
    """The npvdqn Config of a system on an environment (see the module docstring)."""
    from npvdqn.config import Config
    from npvdqn.experiments.presets import SUITES, powered_config

    study_env = next(e for e in SUITES["powered"] if e.name == STUDY_ENVS[env])
    if system in ("npvdqn-dqn", "npvdqn-npv"):
        tuning = json.loads((REPO / "results/study2/tuning.json").read_text())
        settings = dict(tuning[study_env.name]["settings"])
        if steps is not None:
            settings["steps"] = steps
        config = powered_config(study_env, "dqn" if system == "npvdqn-dqn" else "npv",
                                settings, seed=0, seeds=seeds)
        return dataclasses.replace(config, eval_every=config.steps // EVALS,
                                   log_every=config.steps // EVALS, eval_episodes=eval_episodes)
    fields = dict(algo="pqn") if system == "npvdqn-pqn" else dict(algo="npv-pqn",
                                                                  gamma_short=(0.7,))
    budget = PQN_STEPS if steps is None else steps
    return Config(env=study_env.env, seeds=seeds, seed=0, steps=budget,
                  eval_every=budget // EVALS, log_every=budget // EVALS,
                  eval_episodes=eval_episodes, **fields)


def budget_of(system: str, env: str, steps: int | None) -> int:
    if steps is not None:
        return steps
    return (200_000 if system in ("npvdqn-dqn", "npvdqn-npv") else
            PQN_STEPS if system.startswith("npvdqn") else
            SB3_STEPS[env] if system == "sb3-dqn" else PEER_STEPS)


def variants(system: str, seeds: int, threads: Sequence[str] = THREADS) -> list[dict]:
    """The processes tried for a (system, seeds): thread settings, and npvdqn's workers."""
    tried = [{"threads": one, "workers": 1} for one in threads]
    if system.startswith("npvdqn") and seeds > 1 and "one" in threads:
        tried.append({"threads": "one", "workers": 0})  # workers hold one thread each
    return tried


def label(variant: dict) -> str:
    return ("default workers" if variant["workers"] == 0 else
            f"{variant['threads']} {'torch' if variant.get('torch') else 'XLA'} thread"
            f"{'' if variant['threads'] == 'one' else 's'}")


def child_environment(threads: str) -> dict:
    """This environment without the one-thread flag (the child sets it itself for "one")."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = " ".join(env.get("XLA_FLAGS", "").replace(ONE_THREAD_XLA_FLAGS, "")
                                .split())
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO / "src"),
                                                    env.get("PYTHONPATH")) if p)
    return env


def _own_group() -> None:
    """In the child before it starts: a process group of its own (so that stopping it stops
    what it started) that the kernel kills if this process dies, even by SIGKILL (Linux)."""
    os.setsid()
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def run_process(command: list[str], *, threads: str, seeds: int, target: float) -> dict:
    """Start `command`, read its evaluation lines, stop it (its whole process group) once
    every seed has reached `target`; the curves with seconds from just before the start."""
    curves: dict[int, list] = {}
    with tempfile.TemporaryFile("w+") as errors:
        start = time.time()
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=errors, text=True,
                                env=child_environment(threads), preexec_fn=_own_group)
        stopped = False
        try:
            for line in proc.stdout:
                if not line.startswith("{"):
                    continue
                record = json.loads(line)
                curves.setdefault(record["seed"], []).append(
                    (record["time"] - start, record["step"], record["return"]))
                if run_outcome(curves, seeds, target)["share"] == 1.0:
                    stopped = True
                    break
        finally:  # stopped at the target, or this process interrupted: the child goes too
            if stopped or proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
        code = proc.wait()
        total = time.time() - start
        if code and not stopped:
            errors.seek(0)
            last = (errors.read().strip().splitlines() or ["no output"])[-1]
            raise RuntimeError(f"{command[1]} failed (exit code {code}): {last}")
    return {"curves": curves, "stopped_at_target": stopped, "total_seconds": total}


def command_for(system: str, env: str, variant: dict, *, seeds: int, steps: int | None,
                eval_episodes: int, target: float, peers: dict) -> list[str]:
    budget = budget_of(system, env, steps)
    if system.startswith("npvdqn"):
        config = npvdqn_config(system, env, seeds=seeds, steps=steps,
                               eval_episodes=eval_episodes)
        request = {"config": config.to_dict(), **variant}
        return [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(request)]
    python, path = peers[system]
    request = {"system": system, "env": env, "steps": budget, "seeds": seeds, "evals": EVALS,
               "eval_episodes": eval_episodes, "target": target, "threads": variant["threads"],
               "path": path}
    return [python, str(PEER_CHILD), json.dumps(request)]


def npvdqn_child(request: dict) -> None:
    """A `--child` process: train the config, printing each seed's evaluation as a line."""
    if request["threads"] == "default":
        import jax

        jax.devices()  # the backend with XLA's own threads, before make_runner's one thread
    import numpy as np

    import npvdqn
    from npvdqn.config import Config

    config = Config.from_dict(request["config"])

    def observe(periods_done, output, runners):
        now = time.time()
        for seed, value in enumerate(np.asarray(output.eval_returns).mean(axis=1)):
            print(json.dumps({"time": now, "step": periods_done * config.eval_every,
                              "seed": seed, "return": float(value)}), flush=True)

    npvdqn.train(config, workers=request["workers"], observers=[observe])


# ---- options and the rounds ----

def missing_peer(system: str, env: str, peers: dict) -> str | None:
    """Why a system has no row on an environment (None: it has one)."""
    if system == "purejaxrl-dqn" and env != "CartPole-v1":
        return "not run: PureJaxRL's dqn.py publishes CartPole settings only"
    if system in peers and peers[system] is None:
        return {"sb3-dqn": "not installed (a Python with stable-baselines3 and torch: "
                           "--sb3-python)",
                "purejaxrl-dqn": "not run: no copy of dqn.py (--purejaxrl)",
                "purejaxql-pqn": "not run: no copy of purejaxql (--purejaxql)"}[system]
    return None


def check_python(name: str, python: str, modules: str) -> str | None:
    """`python` if it runs and imports `modules`, else None (that peer's row says so)."""
    if not (Path(python).is_file() and os.access(python, os.X_OK)):
        return None
    done = subprocess.run([python, "-c", f"import {modules}"], capture_output=True)
    return python if done.returncode == 0 else None


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        """argparse's own errors (an unknown option, a value that is no integer) as one line."""
        print(f"invalid {message}", file=sys.stderr)
        sys.exit(2)


def parse(argv: Sequence[str]) -> argparse.Namespace:
    parser = _Parser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--envs", default="CartPole-v1,Acrobot-v1",
                        help=f"comma-separated, of {sorted(TARGETS)}")
    parser.add_argument("--systems", default=",".join(SYSTEMS),
                        help=f"comma-separated, of {list(SYSTEMS)}")
    parser.add_argument("--seeds", default="1,10", help="comma-separated seed counts")
    parser.add_argument("--threads", default=",".join(THREADS),
                        help="thread settings tried, comma-separated, of one, default")
    parser.add_argument("--fix-threads", action="store_true",
                        help="from round 2 on, run only the thread setting that was the faster "
                             "in round 1, for each environment, system and seed count")
    parser.add_argument("--eval-episodes", type=int, default=30)
    parser.add_argument("--target", type=float, default=None,
                        help="replace every environment's target (a check on tiny settings)")
    parser.add_argument("--steps", type=int, default=None,
                        help="replace every system's budget (a check on tiny settings)")
    parser.add_argument("--purejaxql", default="/work/peers/purejaxql")
    parser.add_argument("--purejaxql-python", default="/work/peers/purejaxql-venv/bin/python")
    parser.add_argument("--purejaxrl", default="/work/peers/purejaxrl/dqn.py",
                        help="a copy of PureJaxRL's purejaxrl/dqn.py")
    parser.add_argument("--purejaxrl-python",
                        default="/work/peers/purejaxrl-dqn-venv/bin/python")
    parser.add_argument("--sb3-python", default="/work/peers/sb3-venv/bin/python")
    parser.add_argument("--out", type=Path, help="the markdown table (.md); required")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def check(args: argparse.Namespace) -> None:
    """OptionError for a bad option, before anything runs."""
    for name in ("rounds", "eval_episodes"):
        if getattr(args, name) < 1:
            raise OptionError(name, getattr(args, name), "must be an integer >= 1")
    for name, allowed in (("envs", TARGETS), ("systems", SYSTEMS), ("threads", THREADS)):
        for item in getattr(args, name):
            if item not in allowed:
                raise OptionError(name, item, f"must be among {sorted(allowed)}")
    if any(s < 1 for s in args.seeds):
        raise OptionError("seeds", args.seeds, "seed counts must be integers >= 1")
    if args.steps is not None and (args.steps < EVALS * PQN_BATCH or args.steps % (
            EVALS * PQN_BATCH)):
        raise OptionError("steps", args.steps, f"must be a multiple of {EVALS * PQN_BATCH:,} "
                          f"({EVALS} evaluations of whole PQN updates of {PQN_BATCH:,} steps)")
    if args.out is None or args.out.suffix != ".md":
        raise OptionError("out", args.out and str(args.out),
                          "give a path ending in .md (the JSON goes beside it)")


def main(argv: Sequence[str] | None = None) -> None:
    args = parse(sys.argv[1:] if argv is None else argv)
    if args.child:
        npvdqn_child(json.loads(args.child))
        return
    try:
        for name in ("envs", "systems", "threads"):
            setattr(args, name, [s for s in getattr(args, name).split(",") if s])
        try:
            args.seeds = [int(s) for s in args.seeds.split(",")]
        except ValueError:
            raise OptionError("seeds", args.seeds, "comma-separated integers >= 1") from None
        check(args)
    except OptionError as error:
        print(error, file=sys.stderr)
        sys.exit(2)
    peers = {
        "purejaxql-pqn": (check_python("purejaxql-python", args.purejaxql_python,
                                       "jax, omegaconf, gymnax, flax")
                          and Path(args.purejaxql, "purejaxql/pqn_gymnax.py").is_file()
                          and (args.purejaxql_python, args.purejaxql)) or None,
        "purejaxrl-dqn": (check_python("purejaxrl-python", args.purejaxrl_python,
                                       "jax, gymnax, flashbax, chex")
                          and Path(args.purejaxrl).is_file()
                          and (args.purejaxrl_python, args.purejaxrl)) or None,
        "sb3-dqn": (check_python("sb3-python", args.sb3_python,
                                 "stable_baselines3, torch, gymnasium")
                    and (args.sb3_python, None)) or None,
    }
    cases = [(env, system, seeds) for env in args.envs for system in args.systems
             for seeds in args.seeds]
    request = {name: getattr(args, name) for name in RESUMED}
    try:
        records = recorded(args.out, request)
    except OptionError as error:
        print(error, file=sys.stderr)
        sys.exit(2)
    done = {key_of(r): r for r in records}
    commit = git_commit()
    kept: dict[tuple, list] = {case: [] for case in cases}
    first: dict[tuple, str] = {}  # each case's faster setting in round 1 (--fix-threads)
    for index in range(args.rounds):
        for case in cases:
            env, system, seeds = case
            if missing_peer(system, env, peers):
                continue
            target = TARGETS[env] if args.target is None else args.target
            tried = {label({**v, "torch": system == "sb3-dqn"}): v
                     for v in variants(system, seeds, args.threads)}
            if args.fix_threads and index > 0:
                tried = {first[case]: tried[first[case]]}
            outcomes = []
            for name, variant in tried.items():
                key = (index + 1, env, system, seeds, name)
                print(f"round {index + 1}/{args.rounds}: {env} {system} {seeds} seeds, "
                      f"{name}", file=sys.stderr, flush=True)
                run = done.get(key)
                if run is None:
                    command = command_for(system, env, variant, seeds=seeds, steps=args.steps,
                                          eval_episodes=args.eval_episodes, target=target,
                                          peers=peers)
                    run = {"round": index + 1, "env": env, "system": system, "seeds": seeds,
                           "variant": name, "target": target,
                           "started": datetime.now(UTC).isoformat(timespec="seconds"),
                           "load_before": os.getloadavg()[0], "commit": commit,
                           **run_process(command, threads=variant["threads"], seeds=seeds,
                                         target=target)}
                    records.append(run)
                    done[key] = run
                    write_json(args.out, {"request": request, "processes": records,
                                          "finished": False})
                    print(f"  {run['total_seconds']:.1f} s", file=sys.stderr, flush=True)
                else:
                    print(f"  {run['total_seconds']:.1f} s, recorded by an earlier call",
                          file=sys.stderr, flush=True)
                outcomes.append({**run_outcome(run["curves"], seeds, target),
                                 "total_seconds": run["total_seconds"], "variant": name})
            kept[case].append(faster(outcomes))
            if index == 0:
                first[case] = kept[case][0]["variant"]
    rows = []
    for env, system, seeds in cases:
        base = {"env": env, "system": system, "settings": SETTINGS[system], "seeds": seeds}
        why = missing_peer(system, env, peers)
        rows.append({**base, "missing": why} if why else {
            **base, **summarise(kept[(env, system, seeds)]),
            "target": TARGETS[env] if args.target is None else args.target,
            "budget": budget_of(system, env, args.steps)})
    table = markdown(rows)
    print(table)
    write_atomic(args.out, (table + "\n").encode())
    write_json(args.out, {"request": request, "rows": rows, "processes": records,
                          "evals": EVALS, "rounds": args.rounds, "fix_threads": args.fix_threads,
                          "load": list(os.getloadavg()), "cpu_count": os.cpu_count(),
                          "commit": commit, "finished": True})


KEY = ("round", "env", "system", "seeds", "variant")
"""What names a process in the record: its round, its case and its thread setting."""

RESUMED = ("eval_episodes", "target", "steps")
"""The options that make an earlier call's processes this call's: the others (--rounds, --envs,
--systems, --seeds, --threads, --fix-threads) may change from one call to the next."""


def key_of(process: dict) -> tuple:
    return tuple(process[k] for k in KEY)


def recorded(out: Path, request: dict) -> list[dict]:
    """The processes that earlier calls recorded beside `out` for the same `request` ([] where
    there is no record yet), their seeds' curves keyed by int again; OptionError for a record
    that is damaged or of other settings."""
    path = out.with_suffix(".json")
    if not path.exists():
        return []
    try:
        record = json.loads(path.read_text())
        processes = record["processes"]
        for process in processes:
            key_of(process)
            process["curves"] = {int(seed): [tuple(e) for e in curve]
                                 for seed, curve in process["curves"].items()}
            float(process["total_seconds"])
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        raise OptionError("out", str(path), "is not a whole record of this script's processes "
                          "(damaged?): give another --out, or remove it") from None
    if record.get("request") != request:
        raise OptionError("out", str(path), f"holds processes of other settings "
                          f"({record.get('request')}, not {request}): give another --out")
    return processes


def write_json(out: Path, record: dict) -> None:
    """The rounds' records beside the table, after every process (atomically: a kill keeps the
    previous record whole), so that a stopped call keeps what it measured and the same command
    goes on from there."""
    write_atomic(out.with_suffix(".json"), json.dumps(record, indent=1).encode())


if __name__ == "__main__":
    main()
