"""One XLA thread per training process, chosen before JAX starts its CPU backend.

XLA's CPU client makes its thread pool one thread per core that the creating thread may run
on, and runs the independent parts (thunks) of a program on that pool at the same time. The
training step is a chain of small kernels (products of 32 × 120 and smaller, the replay's
gathers, Adam's updates): spread over threads they wait on each other more than they gain.
`python benchmarks/threads.py --rounds 1` on the 2-core machine of issue 15, nothing else
running (2026-12-14): one XLA thread ran CartPole DQN and NPV-DQN, 1 and 10 seeds, at
1.1–1.3 times the steps/s of the default two threads (see the README's speed section).
Worker processes (`parallel.py`) call it too, then hold every thread to their own core once
their programs are compiled (`pin_threads`).

The thread count cannot change once the backend exists, so `one_xla_thread` acts only
before JAX's first computation; a seed's numbers do not depend on the thread count (the
worker-split tests check it).

XLA's concurrency-optimised scheduler is off in every npvdqn process (`no_scheduler_hang`, at
`import npvdqn`, through XLA_FLAGS: as a program's own compiler option it does not take). With
it on, jax 0.10.2's CPU runtime sometimes stops for good in a program of a vmapped scan: every
XLA thread waits on a result none computes, at one thread or many. PureJaxRL's `ppo.py`,
`jax.jit(jax.vmap(make_train(config)))` over 2 keys at 51,200 CartPole transitions, stops
every time with it on and ends in 2 s with it off; npvdqn's own runs and tests stopped now and
then. The scheduler only orders a program's independent instructions, so a run's bits are the
same either way (docs/speed.md, "The XLA hang": runs trained with it on and off, compared).
"""

from __future__ import annotations

import contextlib
import os
import warnings

from jax._src import xla_bridge

# One Eigen thread as well: the product kernels then never wait for a second thread.
ONE_THREAD_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false"


NO_SCHEDULER_HANG_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
"""The XLA flag that turns the concurrency-optimised CPU scheduler off (see above)."""


def no_scheduler_hang() -> bool:
    """Add NO_SCHEDULER_HANG_FLAG to XLA_FLAGS (XLA reads it once, when JAX's backend starts;
    child processes inherit it with the environment); True where it is in effect in this
    process. XLA_FLAGS that already name the scheduler are the user's choice, kept as they
    are. Where the backend has started, the flag is added for child processes only and a
    warning says that this process keeps XLA's scheduler."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" in flags:
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {NO_SCHEDULER_HANG_FLAG}".strip()
    if xla_bridge.backends_are_initialized():
        warnings.warn("JAX's backend started before `import npvdqn`, so this process keeps "
                      "XLA's concurrency-optimised CPU scheduler, with which jax 0.10.2 can "
                      "hang a run; import npvdqn first or set XLA_FLAGS="
                      f"{NO_SCHEDULER_HANG_FLAG} (docs/speed.md, 'The XLA hang')",
                      RuntimeWarning, stacklevel=2)
        return False
    return True


def with_one_thread_flags(flags: str) -> str:
    """XLA_FLAGS `flags` with ONE_THREAD_XLA_FLAGS added (once)."""
    return flags if ONE_THREAD_XLA_FLAGS in flags else f"{flags} {ONE_THREAD_XLA_FLAGS}".strip()


def one_thread_environment() -> dict[str, str]:
    """This process's environment variables with one XLA thread's flags in XLA_FLAGS: for a
    child process that trains or computes on one core of its own (a parallel worker,
    `npvdqn bench`'s matmul processes)."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = with_one_thread_flags(env.get("XLA_FLAGS", ""))
    return env


def one_xla_thread() -> bool:
    """Start JAX's CPU backend with one XLA thread; False (nothing done) if it has started.

    The calling thread is held to one core while the backend is created, so its pool gets
    one thread; then every thread of the process may run on all its cores again.
    """
    if xla_bridge.backends_are_initialized():
        return False
    os.environ["XLA_FLAGS"] = with_one_thread_flags(os.environ.get("XLA_FLAGS", ""))
    cores = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cores)})  # the calling thread (Linux: pid 0 is the caller)
    try:
        xla_bridge.backends()
    finally:
        pin_threads(cores)
    return True


def pin_threads(cores: set[int]) -> None:
    """Let every thread of this process run on `cores` only (threads made later inherit it
    from the thread that makes them)."""
    for thread in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError):  # a thread that has ended since the listing
            os.sched_setaffinity(int(thread), cores)
