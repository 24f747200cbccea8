"""A process that trains in itself starts JAX's backend with one XLA thread (`threads.py`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import pytest

from npvdqn.runners.threads import (
    NO_SCHEDULER_HANG_FLAG,
    ONE_THREAD_XLA_FLAGS,
    no_scheduler_hang,
    one_thread_environment,
    one_xla_thread,
)

# In a fresh interpreter: the XLA pool's threads, XLA_FLAGS and every thread's cores after
# make_runner, and the cores before it (a thread that ends while it is read is skipped).
PROBE = """
import collections, json, os
cores = sorted(os.sched_getaffinity(0))
import npvdqn
from npvdqn.runners import make_runner
make_runner(npvdqn.Config(env="cartpole", steps=2_000, eval_every=1_000), workers=1)
names, thread_cores = collections.Counter(), set()
for t in os.listdir("/proc/self/task"):
    try:  # a thread that ended after the listing is left out
        name = open(f"/proc/self/task/{t}/comm").read().strip()
        thread_cores.add(tuple(sorted(os.sched_getaffinity(int(t)))))
    except (FileNotFoundError, ProcessLookupError):
        continue
    names[name] += 1
print(json.dumps({"xla_threads": names["tf_XLAEigen"], "flags": os.environ["XLA_FLAGS"],
                  "cores": cores, "thread_cores": sorted(thread_cores)}))
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="one core: one thread anyway")
def test_a_one_process_run_gets_one_xla_thread_and_keeps_its_cores():
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}
    done = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    probe = json.loads(done.stdout.splitlines()[-1])
    assert probe["xla_threads"] == 1  # the default is one per core (2 or more here)
    assert probe["flags"] == (f"--xla_cpu_enable_fast_math=false {NO_SCHEDULER_HANG_FLAG} "
                              f"{ONE_THREAD_XLA_FLAGS}")
    assert probe["thread_cores"] == [probe["cores"]]  # no thread left pinned to one core


def test_a_started_backend_is_left_as_it_is(monkeypatch):
    jax.numpy.zeros(1).block_until_ready()  # the backend exists now
    monkeypatch.setenv("XLA_FLAGS", "")
    assert one_xla_thread() is False
    assert os.environ["XLA_FLAGS"] == ""


def test_a_child_gets_the_users_flags_and_one_threads_once(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    assert one_thread_environment()["XLA_FLAGS"] == (
        f"--xla_cpu_enable_fast_math=false {ONE_THREAD_XLA_FLAGS}")
    monkeypatch.setenv("XLA_FLAGS", ONE_THREAD_XLA_FLAGS)
    assert one_thread_environment()["XLA_FLAGS"] == ONE_THREAD_XLA_FLAGS
    monkeypatch.delenv("XLA_FLAGS")
    assert one_thread_environment()["XLA_FLAGS"] == ONE_THREAD_XLA_FLAGS


IMPORT_PROBE = """
import json, os, npvdqn
from jax._src import xla_bridge
print(json.dumps([os.environ.get("XLA_FLAGS"), xla_bridge.backends_are_initialized()]))
"""


@pytest.mark.parametrize(("flags", "after"), [
    (None, NO_SCHEDULER_HANG_FLAG),
    ("--xla_cpu_enable_fast_math=false",
     f"--xla_cpu_enable_fast_math=false {NO_SCHEDULER_HANG_FLAG}"),
    ("--xla_cpu_enable_concurrency_optimized_scheduler=true",  # the user's own choice stays
     "--xla_cpu_enable_concurrency_optimized_scheduler=true"),
])
def test_importing_npvdqn_turns_the_hanging_scheduler_off_before_the_backend_starts(flags, after):
    env = {key: value for key, value in os.environ.items() if key != "XLA_FLAGS"}
    if flags is not None:
        env["XLA_FLAGS"] = flags
    done = subprocess.run([sys.executable, "-c", IMPORT_PROBE], env=env, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads(done.stdout) == [after, False]  # importing npvdqn starts no backend


def test_a_started_backend_warns_and_gives_the_flag_to_children_only(monkeypatch):
    jax.numpy.zeros(1).block_until_ready()
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    with pytest.warns(RuntimeWarning, match="backend started before `import npvdqn`"):
        assert no_scheduler_hang() is False
    assert os.environ["XLA_FLAGS"] == f"--xla_cpu_enable_fast_math=false {NO_SCHEDULER_HANG_FLAG}"


def test_a_process_that_computed_before_importing_npvdqn_is_warned_once():
    code = "import jax; jax.numpy.zeros(1).block_until_ready(); import npvdqn, npvdqn.runners"
    env = {key: value for key, value in os.environ.items() if key != "XLA_FLAGS"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stderr.count("backend started before `import npvdqn`") == 1
