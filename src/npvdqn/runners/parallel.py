"""Split a run's seeds over worker processes, one per CPU core, with results bit for bit unchanged.

XLA's CPU backend runs the trainer's small matrix products on one core, so a batch of seeds
leaves the other cores idle. `run_parallel(config, workers=N)` gives each of N fresh
Python processes a contiguous share of the seeds, pins it to one core (`os.sched_setaffinity`) and
limits its XLA to one thread; every worker compiles and runs the same period program as a
single process would, for its seeds. A seed's result does not depend on which seeds share its
batch (`base.seed_keys`), so the joined output equals the one-process run exactly.

Each program is compiled once: the first worker of each share size compiles it into the
compilation cache (a temporary one when the cache is off, `NPVDQN_JAX_CACHE=off`), and the
workers with shares of the same size start only then, loading it from there; two workers
compiling the same program side by side took as long as one process compiling it alone twice
over. The workers wait until all are ready, so `run_seconds` counts training only.
After each period every worker sends its period output (and, when the caller observes the
run, its training state) to the parent, which joins them along the seed axis and calls the
observers as `CompiledRunner.run` does; `ParallelRunner` is that runner.
"""

from __future__ import annotations

import dataclasses
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from multiprocessing.connection import Client, Listener

import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.config import Config
from npvdqn.errors import ConfigError, WorkerLost
from npvdqn.runners.base import (
    PeriodObserver,
    Trainer,
    TrainOutput,
    loop_periods,
    seed_keys,
    stack_periods,
)
from npvdqn.runners.compiled import CompiledRunner, compile_period, init_runners, make_trainer
from npvdqn.runners.threads import one_thread_environment, one_xla_thread, pin_threads
from npvdqn.util.cache import enable_compilation_cache


def available_cores() -> list[int]:
    """The CPU cores this process may run on."""
    return sorted(os.sched_getaffinity(0))


# `workers=0` splits a run only from this many environment steps (all seeds) on: below it the
# extra processes' start-up and second compile cost more CPU than the split saves.
AUTO_MIN_TOTAL_STEPS = 100_000


def resolve_workers(workers: int, seeds: int, total_steps: int | None = None) -> int:
    """The number of processes to use: `workers`, or one per available core when 0; ≤ seeds.

    With 0 and `total_steps` (all seeds together) below AUTO_MIN_TOTAL_STEPS, one process.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ConfigError("workers", workers, "must be an integer >= 0 (0: one per CPU core)")
    if workers == 0:
        small = total_steps is not None and total_steps < AUTO_MIN_TOTAL_STEPS
        workers = 1 if small else len(available_cores())
    return max(1, min(workers, seeds))


def split_seeds(config: Config, workers: int) -> list[Config]:
    """Contiguous shares of the config's seeds, as equal as possible, in seed order."""
    base, extra = divmod(config.seeds, workers)
    shares, first = [], config.seed
    for index in range(workers):
        count = base + (index < extra)
        shares.append(dataclasses.replace(config, seed=first, seeds=count))
        first += count
    return shares


def _to_host(tree):
    """Numpy copies of a pytree; PRNG key arrays become their raw key data (picklable)."""
    def one(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return np.asarray(jax.random.key_data(x))
        return np.asarray(x)

    return jax.tree.map(one, tree)


def _worker(index: int, address: str, authkey: bytes) -> None:
    """One worker: receive its share, compile, report ready, wait for `go`, run, send periods."""

    # Ctrl-C reaches the whole process group, and so may SIGTERM (`timeout`, a scheduler); the
    # parent alone answers them (and ends us).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    conn = Client(address, authkey=authkey)
    try:
        conn.send(("hello", index))
        config_dict, core, cache_dir, send_state = conn.recv()
        start = time.perf_counter()
        one_xla_thread()  # one XLA pool thread; compiling uses every core (the others wait) ...
        if cache_dir:
            enable_compilation_cache(cache_dir)
        config = Config.from_dict(config_dict)
        keys = seed_keys(config)
        trainer = make_trainer(config)
        runners = init_runners(trainer, keys)
        period = compile_period(trainer, runners, keys)
        pin_threads({core})  # ... training, this worker's core only
        conn.send(("ready", time.perf_counter() - start))
        conn.recv()  # go

        def send(done, output, runners):
            state = _to_host(runners) if send_state or done == config.num_evals else None
            conn.send(("period", output, state))

        loop_periods(period, runners, keys, first=0, last=config.num_evals, on_period=send)
    except BaseException as error:  # the parent raises it again with the worker's message
        try:
            conn.send(("error", f"{type(error).__name__}: {error}"))
        except OSError:  # the parent has gone (killed): no one to tell, nothing to print
            os._exit(1)
        raise
    finally:
        conn.close()


def _worker_environment() -> dict:
    """The workers' environment: the user's, with one XLA thread's flags (a worker owns one
    core, its pool has one thread; more threads only contend for it)."""
    return one_thread_environment()


def _receive(conn, expected: str):
    try:
        message = conn.recv()
    except (EOFError, OSError):  # the worker's end closed: it was killed or ran out of memory
        raise WorkerLost("a training worker ended without a word (killed, or out of "
                         "memory)") from None
    if message[0] == "error":
        raise WorkerLost(f"a training worker failed: {message[1]}")
    assert message[0] == expected, message[0]
    return message[1:]


def _join_seeds(parts):
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=0), *parts)


def compile_waves(shares: Sequence[Config]) -> list[list[int]]:
    """The workers in two waves: the first of each seed count (they compile), then the rest
    (their programs, of the same shapes, are in the cache by then); one wave if none repeats."""
    first = {}
    for index, share in enumerate(shares):
        first.setdefault(share.seeds, index)
    leaders = sorted(first.values())
    followers = [index for index in range(len(shares)) if index not in leaders]
    return [leaders, followers] if followers else [leaders]


def _state_from_host(tree, like):
    """The joined numpy state as jax arrays, key data wrapped back into PRNG keys."""
    def one(x, ref):
        if jax.dtypes.issubdtype(ref.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(jnp.asarray(x))
        return jnp.asarray(x)

    return jax.tree.map(one, tree, like)


def _report_early_exits(processes, address, authkey: bytes, connected: threading.Event) -> None:
    """Stand in for a worker that died before it connected, so `accept` does not wait forever.

    A worker that exits while the parent still waits for its hello gets an "error" message
    sent in its place; once every worker has connected this returns.
    """

    pending = {index: process for index, process in enumerate(processes)}
    while pending and not connected.is_set():
        for index, process in list(pending.items()):
            code = process.poll()
            if code is None:
                continue
            del pending[index]
            if code != 0:
                try:
                    with Client(address, family="AF_UNIX", authkey=authkey) as conn:
                        conn.send(("error", f"worker {index} exited with code {code} before "
                                            "it connected (see its output above)"))
                except OSError:
                    return  # the parent has stopped listening: nothing left to unblock
        time.sleep(0.2)


def _accept_workers(listener: Listener, count: int) -> list:
    """The `count` workers' connections, in the order of their indices."""
    conns = [None] * count
    for _ in range(count):
        conn = listener.accept()
        (index,) = _receive(conn, "hello")
        conns[index] = conn
    return conns


def _compile_in_waves(conns: list, shares: list[Config], cores: list[int], cache: str, *,
                      observed: bool) -> None:
    """Hand each worker its share, core and cache, and wait wave by wave until it compiled."""
    for wave in compile_waves(shares):
        for index in wave:
            conns[index].send((shares[index].to_dict(), cores[index % len(cores)], cache,
                               observed))
        for index in wave:
            _receive(conns[index], "ready")


def _collect_periods(conns: list, num_evals: int, like, observers: Sequence[PeriodObserver]
                     ) -> tuple[list, object]:
    """Every period's outputs, all seeds joined, and the last state sent (None if none was),
    handing each period to the observers as it arrives."""
    outputs, state = [], None
    for index in range(num_evals):
        parts = [_receive(conn, "period") for conn in conns]
        outputs.append(_join_seeds([output for output, _ in parts]))
        if parts[0][1] is not None:
            state = _state_from_host(_join_seeds([s for _, s in parts]), like)
        for observe in observers:
            observe(index + 1, outputs[-1], state)
    return outputs, state


def _wait_for(processes: list[subprocess.Popen]) -> None:
    for process in processes:
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()


def run_parallel(config: Config, *, workers: int, observers: Sequence[PeriodObserver] = (),
                 trainer: Trainer | None = None) -> tuple[TrainOutput, dict]:
    """`CompiledRunner.run` with the seeds split over `workers` processes; the same output.
    `trainer`: the run's own (the parent reads its state's shapes), else one is built."""
    shares = split_seeds(config, workers)
    cores = available_cores()
    cache_dir = jax.config.jax_compilation_cache_dir
    authkey = secrets.token_bytes(16)
    start = time.perf_counter()
    processes = []
    # Fresh interpreters (not multiprocessing's spawn, which re-imports the caller's script).
    with tempfile.TemporaryDirectory() as folder, Listener(
            os.path.join(folder, "workers"), family="AF_UNIX", authkey=authkey) as listener:
        for index in range(len(shares)):
            code = (f"from npvdqn.runners.parallel import _worker; "
                    f"_worker({index}, {listener.address!r}, {authkey!r})")
            processes.append(subprocess.Popen([sys.executable, "-c", code],
                                              env=_worker_environment()))
        trainer = trainer or make_trainer(config)
        like = jax.eval_shape(trainer.init, seed_keys(config))  # while they start
        connected = threading.Event()
        watchdog = threading.Thread(target=_report_early_exits, daemon=True,
                                    args=(processes, listener.address, authkey, connected))
        watchdog.start()
        try:
            conns = _accept_workers(listener, len(shares))
            connected.set()
            # Each program is compiled once: the first worker of each share size compiles
            # into the compilation cache (a temporary one if it is off), the rest load it.
            cache = cache_dir or os.path.join(folder, "compiled")
            _compile_in_waves(conns, shares, cores, cache, observed=bool(observers))
            compile_seconds = time.perf_counter() - start
            start = time.perf_counter()
            for conn in conns:
                conn.send("go")
            outputs, state = _collect_periods(conns, config.num_evals, like, observers)
            run_seconds = time.perf_counter() - start
        except BaseException:  # Ctrl-C or a failed observer: the workers' results are moot
            for process in processes:
                process.kill()
            raise
        finally:
            _wait_for(processes)
    return stack_periods(outputs, state), {"compile_seconds": compile_seconds,
                                           "run_seconds": run_seconds, "workers": workers}


class ParallelRunner(CompiledRunner):
    """A `CompiledRunner` whose seeds are split over `workers` processes (one per core)."""

    def __init__(self, config: Config, workers: int):
        super().__init__(config)
        self.workers = workers

    def run(self, *, observers: Sequence[PeriodObserver] = (),
            start_from=None) -> tuple[TrainOutput, dict]:
        if start_from is not None:
            raise ConfigError("workers", self.workers, "a run resumes in one process: give "
                              "workers=1 with start_from")
        return run_parallel(self.config, workers=self.workers, observers=observers,
                            trainer=self.trainer)
