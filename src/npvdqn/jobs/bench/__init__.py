"""`npvdqn bench`: the project's DQN and NPV-DQN against the machine's limits, PureJaxRL and SB3.

One round measures environment steps per second (all seeds together, compile time apart, the
median of `repeats` runs) of:

- npvdqn's DQN and NPV-DQN (separate networks and shared trunk) on both test beds, 1 and 10
  seeds, each in one process and its 10 seeds also over one process per core, in the issue's
  settings (`issue`: Config's defaults, one update per step, batch 32, learning from step
  1,000), and DQN and the study's NPV-DQN on CartPole in the second study's settings (`study`:
  `presets.powered_config`, an update every 10 steps on batches of 128);
- PureJaxRL's DQN from a copy of its `dqn.py` (`--purejaxrl PATH`) in the same two settings,
  each case a fresh process (`bench/purejaxrl.py`) under `--purejaxrl-python`, once with one
  XLA thread and once with XLA's default thread per core; the faster is the one compared;
- Stable-Baselines3's DQN (the `bench` extra) with every setting of the issue's DQN config
  (`sb3_kwargs`) and one torch thread;
- the matrix-multiply rate of each row's own products (a compiled loop of one minibatch's
  forward and backward pass), the median of `matmul_repeats` fresh processes started with the
  row's XLA thread flags, and the share of it the row's useful arithmetic reaches; a share
  above 100% means the rate was mismeasured, and is printed as broken, not as a share.

npvdqn's timed runs evaluate as little as Config allows (`evaluations_off`: one greedy
episode per seed, at the end; PureJaxRL and SB3 evaluate nothing). Ratios are taken between
rows of one round; `--rounds N` runs N rounds, each a fresh process, and gives each ratio's
median, min and max over them.
"""

from __future__ import annotations

import dataclasses
import json as json_lib
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from npvdqn.config import PRESETS, Config
from npvdqn.core.schedules import learns_at
from npvdqn.errors import ConfigError
from npvdqn.jobs.presets import SUITES, powered_config
from npvdqn.runners import make_runner, one_thread_environment
from npvdqn.runners.parallel import available_cores, resolve_workers
from npvdqn.runners.threads import ONE_THREAD_XLA_FLAGS, one_xla_thread, pin_threads
from npvdqn.util.cache import enable_compilation_cache

BEDS = {"cartpole": (4, 2), "gridworld": (4, 4)}  # observation size, number of actions
VARIANTS = {"dqn": dict(algo="dqn"), "npv": dict(algo="npv", layout="separate"),
            "npv-shared": dict(algo="npv", layout="shared")}
# The DQN family's cost (gridworld, 10 seeds): heads H = 1, 2, 3, 5 in both layouts, and
# each DQN variant on NPV-DQN's two heads.
FAMILY = {
    **{f"H={h} {layout}": dict(algo="dqn" if h == 1 else "npv", layout=layout,
                               gamma_short=(0.9, 0.8, 0.7, 0.6)[: h - 1] or (0.7,))
       for h in (1, 2, 3, 5) for layout in ("separate", "shared")},
    "npv per": dict(algo="npv", per=True),
    "npv n-step 3": dict(algo="npv", n_step=3),
    "npv dueling": dict(algo="npv", dueling=True),
    "npv c51": dict(algo="npv", distributional="c51"),
    "npv qr": dict(algo="npv", distributional="qr"),
    "npv noisy": dict(algo="npv", noisy=True),
    "npv rainbow": dict(algo="npv", **PRESETS["rainbow"]),
    "npv growing gamma": dict(algo="npv", gamma_schedule="growing"),
}
ISSUE_LEARNING_STARTS = 1_000
STUDY_AGENTS = ("dqn", "npv")  # presets.POWERED_AGENTS: DQN, and NPV-DQN (shared, intent, gap)
XLA_THREADS = ("one", "default")  # PureJaxRL's two cases: one XLA thread, or one per core
PUREJAXRL_CHILD = Path(__file__).resolve().with_name("purejaxrl.py")
# What a venv for PureJaxRL's dqn.py needs: its upstream copy unpacks gymnax 0.0.x's five-value
# step (0.0.9 imports six undeclared); a copy ported to gymnax 1.x's six values needs 1.x.
GYMNAX_0_PACKAGES = "'gymnax==0.0.9' six flashbax chex"
GYMNAX_1_PACKAGES = "'gymnax>=1.0' flashbax chex"
SB3_UNMATCHED = (
    "loss: SB3's DQN always minimises the Huber (smooth L1) loss, the others the squared error",
    "warm-up: before learning_starts SB3 acts uniformly at random without the network",
)
"""What SB3's DQN cannot be set to match (neither changes the arithmetic of an update)."""


# ---- the configs timed ----

def evaluations_off(steps: int) -> dict:
    """The Config fields of as few evaluations as Config allows: one greedy episode per seed,
    at the end. Evaluations draw from their own keys (`runners.base.eval_period_keys`), so
    training is the same with any of them; tests/test_bench.py checks it."""
    return {"eval_every": steps, "eval_episodes": 1}


def timed_config(settings: str, bed: str, variant: str, seeds: int, steps: int) -> Config:
    """The config of one npvdqn row: `issue` (Config's defaults, learning from step 1,000, the
    variant's fields) or `study` (CartPole in the second study's settings, its agent's fields),
    evaluations off as far as Config allows."""
    if settings == "study":
        cartpole = next(env for env in SUITES["powered"] if env.name == "cartpole")
        study = powered_config(cartpole, variant, {"steps": steps}, seed=0, seeds=seeds)
        return dataclasses.replace(study, **evaluations_off(steps))
    return Config(env=bed, seeds=seeds, steps=steps, learning_starts=ISSUE_LEARNING_STARTS,
                  **evaluations_off(steps), **(VARIANTS.get(variant) or FAMILY[variant]))


class Case(NamedTuple):
    """One npvdqn row to time: its labels, the processes it trains in and its config."""

    settings: str
    bed: str
    variant: str
    seeds: int
    workers: int  # as asked (0: one per core)
    processes: int  # as resolved
    config: Config


def plan_cases(*, steps: int, quick: bool, family: bool, study: bool, workers: int
               ) -> list[Case]:
    """Every npvdqn row of a round; a ConfigError (bad steps or workers) before any timing.

    1 seed in one process; 10 seeds in one process and, where that is more than one, over
    the worker processes (a run of few steps in all trains in one process,
    runners.parallel.AUTO_MIN_TOTAL_STEPS).
    """
    beds, variants, seed_counts = tuple(BEDS), tuple(VARIANTS), (1, 10)
    family_cases, study_agents = (tuple(FAMILY) if family else ()), STUDY_AGENTS
    if quick:
        beds, variants, seed_counts = ("cartpole",), ("dqn", "npv"), (10,)
        family_cases = ("H=3 separate",) if family else ()
        study_agents = ("dqn",)
    processes = resolve_workers(workers, 10, 10 * steps)
    ten_seeds = (1, workers) if processes > 1 else (1,)
    labels = [("issue", bed, variant, seeds, case_workers)
              for bed in beds for variant in variants for seeds in seed_counts
              for case_workers in ((1,) if seeds == 1 else ten_seeds)]
    labels += [("issue", "gridworld", name, 10, case_workers) for name in family_cases
               for case_workers in ten_seeds]
    if study:
        labels += [("study", "cartpole", agent, seeds, case_workers)
                   for agent in study_agents for seeds in seed_counts
                   for case_workers in ((1,) if seeds == 1 else ten_seeds)]
    cases = []
    for settings, bed, variant, seeds, case_workers in labels:
        config = timed_config(settings, bed, variant, seeds, steps)
        cases.append(Case(settings, bed, variant, seeds, case_workers,
                          resolve_workers(case_workers, seeds, seeds * steps), config))
    return cases


# ---- useful arithmetic and the machine's rate for it ----

def product_shapes(obs_size: int, hidden: tuple[int, ...], outputs: int) -> list[tuple]:
    """(in, out) of each dense layer of the MLP."""
    sizes = [obs_size, *hidden, outputs]
    return list(zip(sizes[:-1], sizes[1:], strict=True))


def last_layer_outputs(config: Config, num_actions: int) -> int:
    """One head's outputs: an action value each, times the atoms (C51) or quantiles (QR-DQN)
    of a distributional head (a dueling head's value stream is not counted, as before)."""
    per_action = {"none": 1, "c51": config.atoms, "qr": config.quantiles}[config.distributional]
    return num_actions * per_action


def step_flops(config: Config, obs_size: int, num_actions: int) -> tuple[float, float]:
    """Useful matrix FLOPs (2·m·n·k per product) of one step: (acting only, with an update).

    Acting: a forward pass on one observation. An update: the target forward on the batch,
    the online forward on the batch and its backward (weight gradients of every layer, input
    gradients of every layer but the first), for every network of the layout.
    """
    batch = config.batch_size
    outputs = last_layer_outputs(config, num_actions)
    if config.layout == "shared":
        networks = [product_shapes(obs_size, config.hidden, outputs * config.num_horizons)]
    else:
        networks = [product_shapes(obs_size, config.hidden, outputs)] * config.num_horizons
    act = update = 0.0
    for layers in networks:
        forward = sum(2 * n_in * n_out for n_in, n_out in layers)  # per sample
        act += forward
        input_grads = sum(2 * n_in * n_out for n_in, n_out in layers[1:])
        update += batch * (3 * forward + input_grads)
    return act, act + update


def updates_made(config: Config) -> int:
    """The gradient steps of one seed's whole run: the steps where `learns_at` says so."""
    return int(np.sum(learns_at(config, np.arange(config.steps))))


def useful_flops(config: Config, obs_size: int, num_actions: int) -> float:
    """Useful matrix FLOPs of one seed's whole run (an update where `learns_at` says so)."""
    act, with_update = step_flops(config, obs_size, num_actions)
    updates = updates_made(config)
    return (config.steps - updates) * act + updates * with_update


def matmul_rate(obs_size: int, hidden: tuple[int, ...], num_actions: int, *, batch: int = 32,
                iterations: int = 20_000, repeats: int = 3) -> float:
    """FLOP/s of a compiled loop of one minibatch's forward and backward products.

    Each iteration runs the products of `step_flops`'s online forward and backward pass on
    weights that the previous iteration changed, so nothing is hoisted out of the loop.
    """
    import jax
    import jax.numpy as jnp

    layers = product_shapes(obs_size, hidden, num_actions)
    keys = jax.random.split(jax.random.key(0), len(layers) + 1)
    weights = [jax.random.normal(k, shape, jnp.float32) * 0.1 for k, shape in zip(keys, layers,
                                                                                  strict=False)]
    x = jax.random.normal(keys[-1], (batch, obs_size), jnp.float32)

    def iteration(_, weights):
        activations = [x]
        for w in weights[:-1]:
            activations.append(jax.nn.relu(activations[-1] @ w))  # [B, n_out]
        grad = activations[-1] @ weights[-1]  # [B, A], stands in for dL/dq
        new = list(weights)
        for i in range(len(weights) - 1, -1, -1):
            new[i] = weights[i] - 1e-6 * (activations[i].T @ grad)  # [n_in, n_out]
            if i:
                grad = (grad @ weights[i].T) * (activations[i] > 0)  # [B, n_in]
        return new

    run = jax.jit(lambda w: jax.lax.fori_loop(0, iterations, iteration, w))
    jax.block_until_ready(run(weights))
    flops = iterations * batch * sum(
        2 * n_in * n_out * (3 if i else 2) for i, (n_in, n_out) in enumerate(layers))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(weights))
        times.append(time.perf_counter() - start)
    return flops / statistics.median(times)


def matmul_child(core: int | None, obs_size: int, hidden: tuple[int, ...], num_actions: int,
                 *, batch: int, iterations: int) -> None:
    """In a fresh process: print matmul_rate with one XLA thread, as a training process runs;
    held to `core` as a worker is (None: the whole machine, as a one-process run)."""
    one_xla_thread()
    if core is not None:
        pin_threads({core})
    print(matmul_rate(obs_size, hidden, num_actions, batch=batch, iterations=iterations))


def matmul_peak(bed: str, hidden: tuple[int, ...], *, batch: int, processes: int,
                repetitions: int, iterations: int) -> dict:
    """GFLOP/s of the bed's network products over `processes` concurrent fresh processes (one
    per core when more than one, with the workers' XLA flags), summed; the median, min and max
    of `repetitions` such measurements, each with fresh processes."""
    obs_size, num_actions = BEDS[bed]
    cores = available_cores()
    env = one_thread_environment() if processes > 1 else dict(os.environ)
    rates = []
    for _ in range(repetitions):
        children = []
        for index in range(processes):
            core = cores[index % len(cores)] if processes > 1 else None
            code = (f"from npvdqn.jobs.bench import matmul_child; "
                    f"matmul_child({core!r}, {obs_size}, {tuple(hidden)}, {num_actions}, "
                    f"batch={batch}, iterations={iterations})")
            children.append(subprocess.Popen([sys.executable, "-c", code], env=env,
                                             stdout=subprocess.PIPE, text=True))
        rates.append(sum(float(child.communicate()[0].split()[-1]) for child in children) / 1e9)
    return {"bed": bed, "batch": batch, "processes": processes,
            "gflops": statistics.median(rates), "gflops_min": min(rates),
            "gflops_max": max(rates), "repetitions": repetitions}


def share_of_peak(gflops: float, peak_gflops: float) -> dict:
    """The fraction of the measured rate a row reaches; above 1 the rate was mismeasured (the
    row cannot outrun a loop of its own products), so the share is marked invalid."""
    fraction = gflops / peak_gflops
    return {"flops_fraction": fraction, "share_valid": fraction <= 1.0}


def format_share(fraction: float | None, valid: bool = True) -> str:
    """The "of peak" cell: a percentage, or a flag where the share is broken."""
    if fraction is None:
        return "-"
    return f"{fraction:.0%}" if valid else f"BROKEN ({fraction:.0%} > 100%)"


# ---- the peers, each in its own best setting ----

def purejaxrl_config(config: Config) -> dict:
    """PureJaxRL `dqn.py`'s config dict for the DQN config: one environment per seed, its
    replay, batch, Adam rate, hard target copy, ε schedule and update interval (its network is
    already MLP (120, 84); `config.hidden` must be it).

    PureJaxRL updates after step t when t > LEARNING_STARTS and t % TRAINING_INTERVAL == 0;
    npvdqn when t >= learning_starts and t % train_every == 0 (`learns_at`): LEARNING_STARTS is
    learning_starts − 1 so that both make the same updates.
    """
    unmatched = {"algo": "dqn", "hidden": (120, 84), "double_q": False, "dueling": False,
                 "per": False, "n_step": 1, "loss": "mse", "env": "cartpole"}
    for field, value in unmatched.items():
        if getattr(config, field) != value:
            raise ConfigError(field, getattr(config, field),
                              f"PureJaxRL's dqn.py is timed only with {field}={value!r}")
    return {"NUM_ENVS": 1, "BUFFER_SIZE": config.buffer_size,
            "BUFFER_BATCH_SIZE": config.batch_size, "TOTAL_TIMESTEPS": config.steps,
            "EPSILON_START": config.eps_start, "EPSILON_FINISH": config.eps_end,
            "EPSILON_ANNEAL_TIME": config.exploration_steps,
            "TARGET_UPDATE_INTERVAL": config.target_update_every, "LR": config.lr,
            "LEARNING_STARTS": config.learning_starts - 1,
            "TRAINING_INTERVAL": config.train_every, "LR_LINEAR_DECAY": False,
            "GAMMA": config.gamma, "TAU": 1.0, "ENV_NAME": "CartPole-v1",
            "WANDB_MODE": "disabled"}


def _child_env(threads: str) -> dict:
    """The environment of a PureJaxRL process: this one's, without the one-thread flag that
    this process set for itself (the child sets it again for threads="one")."""
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "").replace(ONE_THREAD_XLA_FLAGS, "").split()
    env["XLA_FLAGS"] = " ".join(flags)
    return env


def _gymnax_advice(path: str, python: str, found: dict) -> ConfigError:
    five = found["expects"] == 5
    needs = ("gymnax 0.0.x (0.0.9 the last), whose step returns 5 values (obs, state, "
             "reward, done, info)" if five else
             "gymnax >= 1.0, whose step returns 6 values (obs, state, reward, terminated, "
             "truncated, info)")
    packages = GYMNAX_0_PACKAGES if five else GYMNAX_1_PACKAGES
    return ConfigError("purejaxrl_python", python,
                       f"{path} unpacks {found['expects']} values from gymnax's step, but "
                       f"gymnax {found['gymnax']} there returns {found['returns']}: the script "
                       f"needs {needs}; make a venv with it (python -m venv V && V/bin/pip "
                       f"install {packages}) and pass --purejaxrl-python V/bin/python")


def _run_purejaxrl(path: str, python: str, request: dict) -> dict:
    """One `bench/purejaxrl.py` process of `python`; a ConfigError (one line) where that Python
    cannot run the script."""
    done = subprocess.run([python, str(PUREJAXRL_CHILD), json_lib.dumps(request)],
                          env=_child_env(request["threads"]), capture_output=True, text=True)
    lines = done.stdout.strip().splitlines()
    if done.returncode or not lines:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise ConfigError("purejaxrl", path, f"PureJaxRL's dqn.py failed under {python}: {last}")
    result = json_lib.loads(lines[-1])
    if result.get("error") == "import":
        raise ConfigError("purejaxrl_python", python,
                          f"cannot run {path}: {result['message']}; it needs JAX, gymnax, "
                          "flashbax and chex (python -m venv V && V/bin/pip install "
                          f"{GYMNAX_0_PACKAGES}, or {GYMNAX_1_PACKAGES} for a script written "
                          "for gymnax 1.x; then --purejaxrl-python V/bin/python)")
    if result.get("error") == "gymnax_step":
        raise _gymnax_advice(path, python, result)
    return result


def check_purejaxrl(path: str, config: Config, *, python: str) -> None:
    """Trace the script under `python` (seconds, nothing compiled), so that a Python that
    cannot run it is a one-line error before anything is timed."""
    _run_purejaxrl(path, python, {"path": path, "config": purejaxrl_config(config), "seeds": 1,
                                  "repeats": 0, "threads": "default", "trace_only": True})


def time_purejaxrl(path: str, config: Config, *, seeds: int, threads: str, repeats: int,
                   python: str) -> dict:
    """Median steps/s of PureJaxRL's DQN for `seeds` seeds (`jax.jit(jax.vmap(train))(keys)`)
    in a fresh process of `python`, with one XLA thread or the default ones, and its compile
    time."""
    request = {"path": path, "config": purejaxrl_config(config), "seeds": seeds,
               "repeats": repeats, "threads": threads, "trace_only": False}
    return {"seeds": seeds, "threads": threads, **_run_purejaxrl(path, python, request)}


def time_purejaxrl_cases(path: str, configs: dict[str, Config], *, repeats: int, python: str,
                         seed_counts: tuple[int, ...] = (1, 10)) -> list[dict]:
    """Every PureJaxRL row: each settings' DQN config × seeds × XLA threads, a fresh process
    each; the faster of the two thread settings of a (settings, seeds) is marked `best`."""
    rows = [{"settings": settings, **time_purejaxrl(path, config, seeds=seeds, threads=threads,
                                                    repeats=repeats, python=python)}
            for settings, config in configs.items() for seeds in seed_counts
            for threads in XLA_THREADS]
    for row in rows:
        rivals = [r["sps"] for r in rows if (r["settings"], r["seeds"]) ==
                  (row["settings"], row["seeds"])]
        row["best"] = row["sps"] == max(rivals)
    return rows


def sb3_kwargs(config: Config, *, seed: int) -> dict:
    """Stable-Baselines3 `DQN(**kwargs)` settings that match the DQN config: exploration,
    replay, Adam rate, batch, update interval, hard target copy, network and gradient (no
    clipping, as npvdqn); the activation by name (`torch.nn.ReLU`), so no torch is needed
    here. SB3 updates after step t when t > learning_starts (and t % train_freq == 0), npvdqn
    when t >= learning_starts: learning_starts − 1 makes the same updates. What SB3 cannot
    match is in SB3_UNMATCHED."""
    unmatched = {"algo": "dqn", "double_q": False, "dueling": False, "per": False,
                 "n_step": 1, "truncation_is_termination": False, "env": "cartpole"}
    for field, value in unmatched.items():
        if getattr(config, field) != value:
            raise ConfigError(field, getattr(config, field),
                              f"SB3's DQN is timed only with {field}={value!r}")
    return {"policy": "MlpPolicy", "learning_rate": config.lr,
            "buffer_size": config.buffer_size, "learning_starts": config.learning_starts - 1,
            "batch_size": config.batch_size, "tau": 1.0, "gamma": config.gamma,
            "train_freq": (config.train_every, "step"), "gradient_steps": 1,
            "target_update_interval": config.target_update_every,
            "exploration_fraction": config.exploration_fraction,
            "exploration_initial_eps": config.eps_start,
            "exploration_final_eps": config.eps_end, "max_grad_norm": math.inf,
            "policy_kwargs": {"net_arch": list(config.hidden), "activation_fn": "ReLU"},
            "seed": seed, "device": "cpu"}


def time_sb3(config: Config, *, repeats: int) -> dict | None:
    """Median steps/s of Stable-Baselines3 DQN on Gymnasium's CartPole-v1 with `sb3_kwargs`
    and one torch thread (torch's default, a thread per core, collapses under any other load);
    None where SB3 is not installed."""
    try:
        import gymnasium as gym
        import torch
        from stable_baselines3 import DQN
    except ImportError:
        return None
    torch.set_num_threads(1)
    rates = []
    for seed in range(repeats):
        kwargs = sb3_kwargs(config, seed=seed)
        activation = getattr(torch.nn, kwargs["policy_kwargs"]["activation_fn"])
        kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], "activation_fn": activation}
        model = DQN(env=gym.make("CartPole-v1"), **kwargs)
        start = time.perf_counter()
        model.learn(total_timesteps=config.steps)
        rates.append(config.steps / (time.perf_counter() - start))
    return {"sps": statistics.median(rates), "sps_min": min(rates), "sps_max": max(rates),
            "torch_threads": 1}


def time_project(config: Config, *, repeats: int, workers: int) -> dict:
    """Median steps/s of the config over `repeats` runs (compile apart), and its compile time."""
    rates, compiles = [], []
    for _ in range(repeats):
        _, timings = make_runner(config, workers=workers).run()
        rates.append(config.steps * config.seeds / timings["run_seconds"])
        compiles.append(timings["compile_seconds"])
    return {"sps": statistics.median(rates), "sps_min": min(rates), "sps_max": max(rates),
            "compile_seconds": compiles[0],
            "workers": resolve_workers(workers, config.seeds, config.seeds * config.steps)}


# ---- a round, its ratios, and several rounds ----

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
        gflops = timing["sps"] * useful_flops(case.config, *BEDS[case.bed]) / steps / 1e9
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
    code = ("import sys; from npvdqn.jobs.bench import run_round_in_child; "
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


def bench(json: bool = False, quick: bool = False, steps: int = 20_000, repeats: int = 3,
          workers: int = 0, sb3_repeats: int = 1, family: bool = True, study: bool = True,
          purejaxrl: str | None = None, purejaxrl_python: str | None = None, rounds: int = 1,
          matmul_repeats: int = 5) -> dict:
    """Benchmark DQN and NPV-DQN against the machine's matmul rate, PureJaxRL and SB3.

    Every case runs in one process, and its 10-seed runs also over `workers` processes.

    Args:
        json: Print one JSON object instead of the table.
        quick: A smoke test: CartPole, 10 seeds, 2,000 steps, one repeat, no SB3.
        steps: Environment steps per seed of each timed run: a multiple of 10 above 1,000
            (the issue settings learn from step 1,000).
        repeats: Timed runs of each case; the median is reported.
        workers: Processes for the 10-seed runs (0: one per CPU core); 1-seed runs use one.
        sb3_repeats: Timed runs of Stable-Baselines3 (0: none).
        family: Also time the DQN family on the gridworld, 10 seeds: H = 1, 2, 3, 5 heads in
            both layouts, prioritized replay, 3-step returns, dueling heads, C51, QR-DQN,
            noisy layers, Rainbow and the growing discount on NPV-DQN's two heads.
        study: Also time DQN and the study's NPV-DQN on CartPole in the second study's
            settings (an update every 10 steps, batch 128), and PureJaxRL in them.
        purejaxrl: Path of a copy of PureJaxRL's `purejaxrl/dqn.py`: also time its DQN, 1 and
            10 seeds, with one XLA thread and with the default threads, a fresh process each.
        purejaxrl_python: The Python that runs it (default: this one), from a venv with JAX
            and the gymnax, flashbax and chex the script was written for.
        rounds: Rounds, each a fresh process; ratios as median, min and max over them.
        matmul_repeats: Fresh-process measurements of each matmul rate; the median is used.
    """
    check_options(steps=steps, rounds=rounds, repeats=repeats, sb3_repeats=sb3_repeats,
                  matmul_repeats=matmul_repeats, purejaxrl=purejaxrl,
                  purejaxrl_python=purejaxrl_python)
    if quick:
        steps, repeats, workers, sb3_repeats, matmul_repeats = 2_000, 1, 1, 0, 1
    plan_cases(steps=steps, quick=quick, family=family, study=study, workers=workers)
    if purejaxrl:
        check_purejaxrl(purejaxrl, timed_config("issue", "cartpole", "dqn", 1, steps),
                        python=purejaxrl_python or sys.executable)
    options = dict(steps=steps, repeats=repeats, workers=workers, sb3_repeats=sb3_repeats,
                   family=family, study=study, quick=quick, matmul_repeats=matmul_repeats,
                   purejaxrl=purejaxrl, purejaxrl_python=purejaxrl_python)
    if rounds == 1:
        result = one_round(**options)
        print(json_lib.dumps(result) if json else round_table(result))
        return result
    results = fresh_rounds(rounds, options)
    result = {"rounds": results, "summary": summarise_rounds(results)}
    print(json_lib.dumps(result) if json else rounds_table(result["summary"]))
    return result


# ---- printing ----

def _table(columns: tuple[str, ...], rows: list[tuple]) -> list[str]:
    """A markdown table; columns named with a trailing ":" are right-aligned."""
    names = [c.rstrip(":") for c in columns]
    rules = ["---:" if c.endswith(":") else "---" for c in columns]
    return ["| " + " | ".join(cells) + " |" for cells in
            (names, rules, *[[str(cell) for cell in row] for row in rows])]


def _broken_line(broken: list[str]) -> list[str]:
    if not broken:
        return []
    return [f"BROKEN MEASUREMENT: {len(broken)} row(s) above 100% of the matmul rate they were "
            f"divided by ({', '.join(broken)}): that rate was mismeasured (load on the "
            "machine?), so no share of it is valid; rerun on a quiet machine"]


def round_table(summary: dict) -> str:
    def sps(r):
        return f"{r['sps']:,.0f} ({r['sps_min']:,.0f}-{r['sps_max']:,.0f})"

    lines = [f"npvdqn bench: {summary['steps']:,} steps per seed, median of "
             f"{summary['repeats']}, {summary['cpu_count']} cores, load "
             f"{summary['load_before'][0]:.2f} -> {summary['load_after'][0]:.2f}",
             f"evaluations in the timed runs: {summary['evaluations']}"]
    lines += [f"matmul rate, {p['bed']} network, batch {p['batch']}, {p['processes']} "
              f"process(es): {p['gflops']:.1f} GFLOP/s (median of {p['repetitions']} fresh "
              f"starts, {p['gflops_min']:.1f}-{p['gflops_max']:.1f})" for p in summary["peaks"]]
    rows = [(r["settings"], r["env"], r["variant"], r["seeds"], r["workers"], "one", sps(r),
             f"{r['compile_seconds']:.1f}", f"{r['gflops']:.1f}",
             format_share(r["flops_fraction"], r["share_valid"])) for r in summary["rows"]]
    rows += [(r["settings"], "cartpole", "PureJaxRL DQN" + " *" * r["best"], r["seeds"], 1,
              r["threads"], sps(r), f"{r['compile_seconds']:.1f}", "-", "-")
             for r in summary["purejaxrl"]]
    if summary["sb3"]:
        rows.append(("issue", "cartpole", "SB3 DQN (PyTorch)", 1, 1, "torch: 1",
                     sps(summary["sb3"]), "-", "-", "-"))
    lines += _table(("settings", "bed", "variant", "seeds:", "procs:", "threads",
                     "steps/s (range):", "compile s:", "GFLOP/s:", "of peak:"), rows)
    if summary["purejaxrl"]:
        lines.append("* the faster of PureJaxRL's two thread settings, the one compared "
                     f"(jax {summary['purejaxrl'][0]['jax']}, gymnax "
                     f"{summary['purejaxrl'][0]['gymnax']})")
    else:
        lines.append("PureJaxRL: not timed (--purejaxrl PATH/TO/purejaxrl/dqn.py)")
    if summary["sb3"]:
        lines.append("SB3: the issue's DQN settings (sb3_settings in --json), one torch "
                     f"thread; not matched: {'; '.join(summary['sb3_unmatched'])}")
    else:
        lines.append(f"SB3: {summary['sb3_status']}")
    lines += _broken_line(summary["broken_shares"])
    lines += [f"same-round ratio {name}: {ratio:.2f}" for name, ratio in summary["ratios"].items()]
    return "\n".join(lines)


def rounds_table(summary: dict) -> str:
    def spread(s, digits=0):
        return f"{s['median']:,.{digits}f} ({s['min']:,.{digits}f}-{s['max']:,.{digits}f})"

    lines = [f"npvdqn bench: {summary['rounds']} rounds, each a fresh process; median over "
             "the rounds (min-max)"]
    lines += [f"matmul rate, {p['bed']} network, batch {p['batch']}, {p['processes']} "
              f"process(es): {spread(p['gflops'], 1)} GFLOP/s" for p in summary["peaks"]]
    rows = [(r["settings"], r["env"], r["variant"], r["seeds"], r["workers"], "one",
             spread(r["sps"]), format_share(r["flops_fraction"], r["share_valid"]))
            for r in summary["rows"]]
    rows += [(r["settings"], "cartpole", "PureJaxRL DQN", r["seeds"], 1, r["threads"],
              spread(r["sps"]), "-") for r in summary["purejaxrl"]]
    if summary["sb3"]:
        rows.append(("issue", "cartpole", "SB3 DQN (PyTorch)", 1, 1, "torch: 1",
                     spread(summary["sb3"]), "-"))
    lines += _table(("settings", "bed", "variant", "seeds:", "procs:", "threads",
                     "steps/s, median (min-max) of rounds:", "of peak (median):"), rows)
    lines += _broken_line(summary["broken_shares"])
    lines += [f"same-round ratio {name}: median {s['median']:.2f} (min {s['min']:.2f}, max "
              f"{s['max']:.2f}; rounds: {', '.join(f'{v:.2f}' for v in s['values'])})"
              for name, s in summary["ratios"].items()]
    return "\n".join(lines)
