"""Time per thunk of a DQN step, npvdqn beside PureJaxRL, from `jax.profiler`'s trace:

    python benchmarks/trace_step.py --seeds 10 [--purejaxrl PATH/dqn.py --python VENV/bin/python]

Each side runs the bench's CartPole DQN (`jobs.bench.cases.timed_config`, issue settings, `--seeds`
seeds in one process, one XLA thread; PureJaxRL's `jax.vmap(train)` in `purejaxrl_config`'s
matched settings) with learning from step 100, so that nearly every step updates: once to
compile and once untraced (its seconds are printed), then once under `jax.profiler.trace`.
For the `--top` thunks with the most time it prints µs per execution (the trace's
durations, summed, over its executions), executions, and the thunk's output shape from the
compiled program's text.

The trace costs time of its own: the traced run takes many times the untraced one, and each
thunk's duration is inflated too. So compare thunks with one another, and the two libraries'
thunks that do the same work, not these times with the bench's. The trace keeps a bounded
number of events: where it dropped some, a thunk's executions are fewer than the steps, and
its time per execution is still its mean over those recorded.

This file imports only the standard library at the top, so that PureJaxRL's Python (which
need not have npvdqn) runs it as its child: `python trace_step.py --child REQUEST_JSON`.
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# npvdqn's PureJaxRL child (stdlib and JAX only), for its script loader and thread flags.
PUREJAXRL_CHILD = Path(__file__).resolve().parents[1] / "src/npvdqn/jobs/bench/purejaxrl.py"
LEARNING_STARTS = 100


def output_shapes(hlo_text: str) -> dict[str, str]:
    """`instruction name -> output type` of every instruction of the compiled program (a tuple
    as "tuple")."""
    found = re.finditer(r"^\s*(?:ROOT )?%([\w.\-]+) = (\(|\S+?\[[^\]]*\])", hlo_text,
                        re.MULTILINE)
    return {match.group(1): "tuple" if match.group(2) == "(" else match.group(2)
            for match in found}


def thunk_times(run, folder: str) -> dict[str, list[float]]:
    """`thunk name -> [µs summed, executions]` of one call of `run` under the profiler."""
    import jax

    with jax.profiler.trace(folder, create_perfetto_trace=True):
        jax.block_until_ready(run())
    path = sorted(glob.glob(f"{folder}/**/perfetto_trace.json.gz", recursive=True))[-1]
    with gzip.open(path) as file:
        trace = json.load(file)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    totals = collections.defaultdict(lambda: [0.0, 0])
    for event in events:
        if event.get("ph") == "X" and not event["name"].startswith(("$", "ThunkExecutor")):
            totals[event["name"]][0] += event.get("dur", 0)
            totals[event["name"]][1] += 1
    return dict(totals)


def profile(run, hlo_text: str) -> dict:
    """Compile (first call), time one untraced call, then trace one."""
    import jax

    jax.block_until_ready(run())
    start = time.perf_counter()
    jax.block_until_ready(run())
    untraced = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        times = thunk_times(run, folder)
        traced = time.perf_counter() - start
    shapes = output_shapes(hlo_text)
    return {"untraced_seconds": untraced, "traced_seconds": traced,
            "thunks": {name: [*value, shapes.get(name, "")] for name, value in times.items()}}


def purejaxrl_child(request: dict) -> dict:
    """In PureJaxRL's Python: its train, vmapped over seeds, profiled."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("purejaxrl_child", PUREJAXRL_CHILD)
    child = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(child)
    child._module("npvdqn_threads", child.THREADS).one_xla_thread()
    import jax

    script = child.load_script(request["path"])
    keys = jax.random.split(jax.random.PRNGKey(0), request["seeds"])
    train = jax.jit(jax.vmap(script.make_train(request["config"])))
    return profile(lambda: train(keys), train.lower(keys).compile().as_text())


def traced_config(seeds: int, steps: int):
    """The bench's CartPole DQN config, learning from step LEARNING_STARTS."""
    import dataclasses

    from npvdqn.jobs.bench.cases import timed_config

    return dataclasses.replace(timed_config("issue", "cartpole", "dqn", seeds, steps),
                               learning_starts=LEARNING_STARTS)


def npvdqn_profile(config) -> dict:
    """npvdqn's period program of `config` (as `compile_period` compiles it), profiled."""
    import jax.numpy as jnp

    from npvdqn.runners.base import seed_keys
    from npvdqn.runners.compiled import compile_period, init_runners, make_trainer

    trainer, keys = make_trainer(config), seed_keys(config)
    period = compile_period(trainer, init_runners(trainer, keys), keys)
    return profile(lambda: period(init_runners(trainer, keys), keys, jnp.int32(0)),
                   period.as_text())


def print_profile(library: str, result: dict, *, steps: int, top: int) -> None:
    print(f"{library}: untraced {result['untraced_seconds']:.2f} s, traced "
          f"{result['traced_seconds']:.2f} s ({steps:,} steps)")
    print("| thunk | µs per execution | executions | output |")
    print("| --- | ---: | ---: | --- |")
    ranked = sorted(result["thunks"].items(), key=lambda item: -item[1][0])[:top]
    for name, (total, count, shape) in ranked:
        print(f"| {name} | {total / count:.1f} | {count:,} | {shape} |")


def main(seeds: int = 10, steps: int = 2_000, top: int = 20, purejaxrl: str | None = None,
         python: str = sys.executable) -> None:
    """Trace both libraries' DQN step (see the module's docstring)."""
    from npvdqn.runners.threads import one_xla_thread

    one_xla_thread()
    config = traced_config(seeds, steps)  # a ConfigError before anything is printed
    print(f"CartPole DQN, issue settings, {seeds} seed(s) in one process, one XLA thread, "
          f"learning from step {LEARNING_STARTS}")
    print_profile("npvdqn", npvdqn_profile(config), steps=steps, top=top)
    if purejaxrl:
        from npvdqn.jobs.bench.peers import purejaxrl_config

        request = {"path": purejaxrl, "config": purejaxrl_config(config), "seeds": seeds}
        done = subprocess.run([python, __file__, "--child", json.dumps(request)],
                              stdout=subprocess.PIPE, text=True, check=True)
        print_profile("PureJaxRL", json.loads(done.stdout.splitlines()[-1]), steps=steps,
                      top=top)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--child"]:
        print(json.dumps(purejaxrl_child(json.loads(sys.argv[2]))))
    else:
        import tyro

        from npvdqn.errors import ConfigError

        try:
            tyro.cli(main)
        except ConfigError as error:  # bad input: one line, exit code 2
            print(f"trace_step: {error}", file=sys.stderr)
            raise SystemExit(2) from None
