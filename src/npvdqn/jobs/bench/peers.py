"""Timing each side: npvdqn's own runs, PureJaxRL's DQN in fresh processes under its own Python
(`bench/purejaxrl.py`, one XLA thread or one per core), and Stable-Baselines3's DQN with the
matched settings and one torch thread."""

from __future__ import annotations

import json as json_lib
import math
import os
import statistics
import subprocess
import time
from pathlib import Path

from npvdqn.config import Config
from npvdqn.errors import ConfigError
from npvdqn.runners import make_runner
from npvdqn.runners.parallel import resolve_workers
from npvdqn.runners.threads import ONE_THREAD_XLA_FLAGS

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
