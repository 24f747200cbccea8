"""A round of `npvdqn bench` (every case once, with the same-round ratios), rounds in fresh
processes, and their summary: each ratio's median, min and max over the rounds."""

from __future__ import annotations

import json as json_lib
import os
import statistics
import subprocess
import sys
from pathlib import Path

from npvdqn.errors import ConfigError
from npvdqn.jobs.bench.arithmetic import achieved_gflops, matmul_peak, share_of_peak
from npvdqn.jobs.bench.cases import ISSUE_LEARNING_STARTS, plan_cases, timed_config
from npvdqn.jobs.bench.peers import (
    SB3_UNMATCHED,
    sb3_kwargs,
    time_project,
    time_purejaxrl_cases,
    time_sb3,
)
from npvdqn.runners.parallel import available_cores, resolve_workers
from npvdqn.runners.threads import one_xla_thread
from npvdqn.util.cache import enable_compilation_cache


def check_options(*, steps: int, rounds: int, repeats: int, sb3_repeats: int, matmul_repeats: int,
                  purejaxrl: str | None, purejaxrl_python: str | None) -> None:
    """A ConfigError (one line: option, value, what is allowed) before anything is timed."""
    for name, value, low in (("rounds", rounds, 1), ("repeats", repeats, 1),
                             ("sb3_repeats", sb3_repeats, 0),
                             ("matmul_repeats", matmul_repeats, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ConfigError(name, value, f"must be an integer >= {low}")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps <= ISSUE_LEARNING_STARTS \
            or steps % 10:
        raise ConfigError("steps", steps, f"must be a multiple of 10 above "
                          f"{ISSUE_LEARNING_STARTS:,} (learning starts at step "
                          f"{ISSUE_LEARNING_STARTS:,}; presets.powered_config builds the study's "
                          "config with an evaluation every steps/10)")
    if purejaxrl is not None and not Path(purejaxrl).is_file():
        raise ConfigError("purejaxrl", purejaxrl, "no such file: give the path of a copy of "
                          "PureJaxRL's purejaxrl/dqn.py (github.com/luchris429/purejaxrl)")
    if purejaxrl_python is not None:
        if purejaxrl is None:
            raise ConfigError("purejaxrl_python", purejaxrl_python,
                              "only with --purejaxrl PATH (it is the Python that runs it)")
        if not (Path(purejaxrl_python).is_file() and os.access(purejaxrl_python, os.X_OK)):
            raise ConfigError("purejaxrl_python", purejaxrl_python,
                              "no such executable: give a Python interpreter, e.g. "
                              "VENV/bin/python of a venv with JAX, gymnax, flashbax and chex")


def find_row(rows: list[dict], variant: str, seeds: int, *, procs: int, env: str = "cartpole",
             settings: str = "issue") -> dict | None:
    """The row of `variant` with `seeds` seeds over `procs` processes, or None."""
    return next((r for r in rows if (r["settings"], r["env"], r["variant"], r["seeds"],
                                     r["workers"]) == (settings, env, variant, seeds, procs)),
                None)


def same_round_ratios(rows: list[dict], reference: list[dict], sb3: dict | None, *,
                      processes: int) -> dict:
    """Ratios of steps/s between rows of this one round (CartPole; `processes` those of the
    10-seed worker rows; PureJaxRL's row the faster of its two thread settings); a ratio whose
    rows were not timed is left out. The study's ratios are prefixed `study `."""
    ratios = {}
    for settings, prefix in (("issue", ""), ("study", "study ")):
        purejaxrl = {r["seeds"]: r["sps"] for r in reference
                     if r["settings"] == settings and r["best"]}

        def sps(variant, seeds, procs, settings=settings):
            row = find_row(rows, variant, seeds, procs=procs, settings=settings)
            return row and row["sps"]

        pairs = {
            "dqn_1seed / purejaxrl_1seed": (sps("dqn", 1, 1), purejaxrl.get(1)),
            "dqn_10seeds_1process / purejaxrl_10seeds": (sps("dqn", 10, 1), purejaxrl.get(10)),
            "npv_1seed / dqn_1seed": (sps("npv", 1, 1), sps("dqn", 1, 1)),
            "npv-shared_1seed / dqn_1seed": (sps("npv-shared", 1, 1), sps("dqn", 1, 1)),
            "npv_10seeds_workers / purejaxrl_10seeds": (sps("npv", 10, processes),
                                                        purejaxrl.get(10)),
        }
        if settings == "issue" and sb3:
            pairs["dqn_1seed / sb3"] = (sps("dqn", 1, 1), sb3["sps"])
            pairs["npv_10seeds_workers / sb3"] = (sps("npv", 10, processes), sb3["sps"])
        ratios.update({prefix + name: top / base for name, (top, base) in pairs.items()
                       if top and base})
    return ratios


def one_round(*, steps: int, repeats: int, workers: int, sb3_repeats: int, family: bool,
              study: bool, quick: bool, matmul_repeats: int, purejaxrl: str | None,
              purejaxrl_python: str | None) -> dict:
    """Time every row of one round in this process (and the fresh ones it starts)."""
    enable_compilation_cache()
    one_xla_thread()  # this process's npvdqn rows run as a one-process `npvdqn train` does
    iterations = 2_000 if quick else 20_000
    cases = plan_cases(steps=steps, quick=quick, family=family, study=study, workers=workers)
    load_before = list(os.getloadavg())
    peaks = {}
    for case in cases:
        key = (case.bed, case.config.batch_size, case.processes)
        if key not in peaks:
            peaks[key] = matmul_peak(case.bed, case.config.hidden, batch=key[1],
                                     processes=key[2], repetitions=matmul_repeats,
                                     iterations=iterations)
    rows = []
    for case in cases:
        timing = time_project(case.config, repeats=repeats, workers=case.workers)
        peak = peaks[(case.bed, case.config.batch_size, case.processes)]
        gflops = achieved_gflops(case.config, case.bed, timing["sps"])
        rows.append({"settings": case.settings, "env": case.bed, "variant": case.variant,
                     "seeds": case.seeds, **timing, "xla_threads": "one", "gflops": gflops,
                     "peak_gflops": peak["gflops"], **share_of_peak(gflops, peak["gflops"])})
    dqn_configs = {settings: timed_config(settings, "cartpole", "dqn", 1, steps)
                   for settings in (("issue", "study") if study else ("issue",))}
    reference = (time_purejaxrl_cases(purejaxrl, dqn_configs, repeats=repeats,
                                      python=purejaxrl_python or sys.executable,
                                      seed_counts=(10,) if quick else (1, 10))
                 if purejaxrl else [])
    sb3 = time_sb3(dqn_configs["issue"], repeats=sb3_repeats) if sb3_repeats else None
    processes = resolve_workers(workers, 10, 10 * steps)
    one_process = peaks.get(("cartpole", 32, 1))
    all_processes = peaks.get(("cartpole", 32, processes), one_process)
    return {
        "npv_sps_10seeds": find_row(rows, "npv", 10, procs=processes)["sps"],
        "dqn_sps_10seeds": find_row(rows, "dqn", 10, procs=processes)["sps"],
        "flops_fraction": find_row(rows, "npv", 10, procs=processes)["flops_fraction"],
        "sb3": sb3,
        "sb3_sps": sb3 and sb3["sps"],
        "sb3_status": ("timed" if sb3 is not None else
                       "not asked (--sb3-repeats 0)" if not sb3_repeats else
                       "not installed (pip install -e '.[bench]')"),
        "sb3_settings": {**sb3_kwargs(dqn_configs["issue"], seed=0), "torch_threads": 1,
                         "max_grad_norm": "inf (no clipping)"},
        "sb3_unmatched": list(SB3_UNMATCHED),
        "purejaxrl": reference,
        "ratios": same_round_ratios(rows, reference, sb3, processes=processes),
        "peaks": list(peaks.values()),
        "matmul_gflops_1process": one_process["gflops"],
        "matmul_gflops_all_processes": all_processes["gflops"],
        "broken_shares": [_label(r) for r in rows if not r["share_valid"]],
        "evaluations": "npvdqn: one greedy episode per seed, at the end (eval_every = steps, "
                       "eval_episodes = 1); PureJaxRL, SB3: none",
        "processes": processes, "steps": steps, "repeats": repeats, "quick": quick,
        "load_before": load_before, "load_after": list(os.getloadavg()),
        "cpu_count": len(available_cores()), "rows": rows,
    }


def _label(row: dict) -> str:
    return (f"{row['settings']} {row['env']} {row['variant']} {row['seeds']} seeds "
            f"{row['workers']} procs")


def run_round_in_child(options: str) -> None:
    """`bench --rounds N`'s child: one round from JSON options, its summary as one JSON line;
    a ConfigError as {"error": [field, value, allowed]} and exit code 2."""
    try:
        print(json_lib.dumps(one_round(**json_lib.loads(options))))
    except ConfigError as error:
        print(json_lib.dumps({"error": [error.field, error.value, error.allowed]}, default=str))
        sys.exit(2)


def fresh_rounds(rounds: int, options: dict) -> list[dict]:
    """`rounds` rounds, each in a fresh process (printing its progress to stderr)."""
    code = ("import sys; from npvdqn.jobs.bench.rounds import run_round_in_child; "
            "run_round_in_child(sys.argv[1])")
    results = []
    for index in range(rounds):
        print(f"npvdqn bench: round {index + 1} of {rounds}", file=sys.stderr, flush=True)
        done = subprocess.run([sys.executable, "-c", code, json_lib.dumps(options)],
                              stdout=subprocess.PIPE, text=True)
        lines = done.stdout.strip().splitlines()
        result = json_lib.loads(lines[-1]) if lines else {}
        if "error" in result:
            raise ConfigError(*result["error"])
        if done.returncode:
            raise RuntimeError(f"bench round {index + 1} failed (exit code {done.returncode})")
        results.append(result)
    return results


def _spread(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values),
            "values": values}


def summarise_rounds(rounds: list[dict]) -> dict:
    """Each row's steps/s and each same-round ratio as median, min and max over the rounds (a
    row or ratio missing from some rounds is summarised over those that have it)."""
    def key(row, *fields):
        return tuple(row[f] for f in fields)

    def spread_rows(name, fields):
        out = []
        for row in rounds[0][name]:
            same = [r for one in rounds for r in one[name] if key(r, *fields) == key(row, *fields)]
            entry = {f: row[f] for f in fields}
            entry["sps"] = _spread([r["sps"] for r in same])
            if "flops_fraction" in row:
                entry["flops_fraction"] = statistics.median(r["flops_fraction"] for r in same)
                entry["share_valid"] = all(r["share_valid"] for r in same)
            out.append(entry)
        return out

    names = list(dict.fromkeys(name for one in rounds for name in one["ratios"]))
    sb3 = [one["sb3"]["sps"] for one in rounds if one.get("sb3")]
    return {
        "rounds": len(rounds),
        "rows": spread_rows("rows", ("settings", "env", "variant", "seeds", "workers")),
        "purejaxrl": spread_rows("purejaxrl", ("settings", "seeds", "threads")),
        "sb3": _spread(sb3) if sb3 else None,
        "ratios": {name: _spread([one["ratios"][name] for one in rounds
                                  if name in one["ratios"]]) for name in names},
        "peaks": [{**{f: p[f] for f in ("bed", "batch", "processes")},
                   "gflops": _spread([q["gflops"] for one in rounds for q in one["peaks"]
                                      if key(q, "bed", "batch", "processes") ==
                                      key(p, "bed", "batch", "processes")])}
                  for p in rounds[0]["peaks"]],
        "broken_shares": sorted({label for one in rounds for label in one["broken_shares"]}),
    }
