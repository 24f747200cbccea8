"""One peer's training run for `benchmarks/time_to_target.py`, in the peer's own Python:

    PEER_PYTHON benchmarks/time_to_target_peers.py REQUEST_JSON

REQUEST_JSON: {"system": "purejaxql-pqn" | "purejaxrl-dqn" | "sb3-dqn", "env" (a gymnax id,
which is also Gymnasium's for SB3), "steps" (env steps per seed), "seeds", "evals" (how
many evaluations over the run), "eval_episodes", "target", "threads" ("one": one XLA thread, or one
torch thread for SB3; "default": the library's own), and "path" (the copy of the peer's code:
purejaxql's repository, PureJaxRL's dqn.py; none for SB3)}.

Prints one JSON line per seed at each evaluation, as soon as it is known:
{"time": the wall clock (time.time()) after the evaluation, "step": env steps of that seed,
"seed": its index, "return": the mean greedy return of the evaluation}. The parent measures
from just before it started this process and stops it once every seed has reached its target.

- purejaxql's PQN: `pqn_gymnax.py` with `pqn_cartpole.yaml` (the config
  `benchmarks/purejaxql_pqn.py` composes) and its own test (TEST_NUM_ENVS greedy
  environments every TEST_INTERVAL of the updates, the mean over the episodes they finish),
  inside its own compiled program. Its wandb callback (on for any WANDB_MODE but
  "disabled", with WANDB_LOG_ALL_SEEDS naming each seed's key) is how the wall time of each
  test leaves that program: `wandb.log` is replaced by a function that prints the line, so
  nothing is sent anywhere and the program is the script's own.
- PureJaxRL's DQN: `dqn.py`'s `make_train` with the config of its `main()`. It records no
  greedy evaluation, so its `jax.lax.scan` over the updates is run in `evals` equal parts
  (the same update function, state carried over: the updates are those of one scan) and
  between parts `eval_episodes` greedy episodes per seed are played with its QNetwork.
  `PEER_PYTHON benchmarks/time_to_target_peers.py --check-parts PATH/dqn.py` compares the
  parameters of one scan and of the parts (20,000 steps, 4 parts, 2 seeds).
- SB3's DQN: rl-baselines3-zoo's `hyperparams/dqn.yml` for the environment, seeds one after
  the other in this process; `evaluate_policy` (deterministic, `eval_episodes` episodes on a
  separate environment) every steps/evals steps. A seed whose evaluation reaches the target
  stops there and the next one starts (the seeds that run together in one program stop
  when the last of them gets there, which the parent does).

This file imports the standard library and what each peer needs; never npvdqn, which that
Python need not have (one XLA thread is set with npvdqn's runners/threads.py, taken by path).
"""

from __future__ import annotations

import importlib.util
import json
import sys
import time
import types
from pathlib import Path

HERE = Path(__file__).resolve().parent
THREADS = HERE.parent / "src" / "npvdqn" / "runners" / "threads.py"

PUREJAXRL_MAIN = {"NUM_ENVS": 10, "BUFFER_SIZE": 10_000, "BUFFER_BATCH_SIZE": 128,
                  "EPSILON_START": 1.0, "EPSILON_FINISH": 0.05, "EPSILON_ANNEAL_TIME": 250_000,
                  "TARGET_UPDATE_INTERVAL": 500, "LR": 2.5e-4, "LEARNING_STARTS": 10_000,
                  "TRAINING_INTERVAL": 10, "LR_LINEAR_DECAY": False, "GAMMA": 0.99,
                  "TAU": 1.0, "WANDB_MODE": "disabled"}
"""PureJaxRL dqn.py's `main()` config (its budget, TOTAL_TIMESTEPS 5e5, is the request's)."""

SB3_ZOO = {
    "CartPole-v1": dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
                        learning_starts=1000, gamma=0.99, target_update_interval=10,
                        train_freq=256, gradient_steps=128, exploration_fraction=0.16,
                        exploration_final_eps=0.04, net_arch=[256, 256]),
    "Acrobot-v1": dict(learning_rate=6.3e-4, batch_size=128, buffer_size=50_000,
                       learning_starts=0, gamma=0.99, target_update_interval=250,
                       train_freq=4, gradient_steps=-1, exploration_fraction=0.12,
                       exploration_final_eps=0.1, net_arch=[256, 256]),
}
"""rl-baselines3-zoo hyperparams/dqn.yml (commit ce95481), policy MlpPolicy; its budgets
(n_timesteps 5e4 and 1e5) are the request's steps."""


def emit(step: int, seed: int, value: float) -> None:
    print(json.dumps({"time": time.time(), "step": int(step), "seed": int(seed),
                      "return": float(value)}), flush=True)


def _module(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _Over:
    """`base` with some attributes replaced (a module seen through other names)."""

    def __init__(self, base, **over):
        self._base = base
        self.__dict__.update(over)

    def __getattr__(self, name):
        return getattr(self._base, name)


def purejaxql_pqn(request: dict) -> None:
    import jax
    import numpy as np

    sys.path.insert(0, str(HERE))
    from purejaxql_pqn import purejaxql_config

    path = Path(request["path"])
    config = purejaxql_config(path, env=request["env"], steps=request["steps"],
                              seeds=request["seeds"], seed=0)
    config.update(TEST_INTERVAL=1 / request["evals"], WANDB_MODE="offline",
                  WANDB_LOG_ALL_SEEDS=True)
    module = _module("pqn_gymnax", path / "purejaxql/pqn_gymnax.py")
    rngs = jax.random.split(jax.random.PRNGKey(config["SEED"]), config["NUM_SEEDS"])
    seed_of = {int(k): i for i, k in enumerate(np.asarray(rngs)[:, 0])}  # train's rng[0]
    train = module.make_train(config)  # sets config["NUM_UPDATES"]
    interval = int(config["NUM_UPDATES"] * config["TEST_INTERVAL"])

    def log(metrics, step=None):
        if int(metrics["update_steps"]) % interval:
            return
        seed = next(seed_of[int(k[3:].split("/")[0])] for k in metrics if k.startswith("rng"))
        emit(metrics["env_step"], seed, metrics["test/returned_episode_returns"])

    module.wandb = types.SimpleNamespace(log=log)
    jax.block_until_ready(jax.jit(jax.vmap(train))(rngs))


def load_dqn(path: str, name: str = "purejaxrl_dqn") -> types.ModuleType:
    """The copy of dqn.py (an empty stand-in for its unused wandb where none is installed)."""
    sys.modules.setdefault("wandb", types.ModuleType("wandb"))
    return _module(name, Path(path))


def in_parts(module: types.ModuleType, config: dict, part: int):
    """dqn.py's run in parts: (start, advance), both `(rng) -> runner_state` and
    `(rng, runner_state) -> runner_state` for one seed, to be vmapped and jitted. `advance`
    runs `part` iterations of the script's own update function from the given state: its
    `jax.lax.scan` is pointed at one that starts from that state (start: 0 iterations), so
    the parts together make the updates of its one scan (the init that `train` computes again
    is unused)."""
    import jax

    held = {"length": 0}

    def scan(f, init, xs, length):
        return jax.lax.scan(f, held.get("state", init), xs, held["length"])

    module.jax = _Over(jax, lax=_Over(jax.lax, scan=scan), tree_map=jax.tree.map)
    train = module.make_train(dict(config))

    def start(rng):
        held.pop("state", None)
        held["length"] = 0
        return train(rng)["runner_state"]

    def advance(rng, state):
        held["state"], held["length"] = state, part
        return train(rng)["runner_state"]

    return start, advance


def check_parts(path: str, *, steps: int = 20_000, parts: int = 4, seeds: int = 2) -> dict:
    """dqn.py's final parameters after `steps` (main's config, CartPole) as one scan and in
    `parts` parts, for `seeds` seeds: whether they are the same bits, and the largest
    difference."""
    import jax
    import numpy as np

    config = dict(PUREJAXRL_MAIN, ENV_NAME="CartPole-v1", TOTAL_TIMESTEPS=steps)
    rngs = jax.random.split(jax.random.PRNGKey(0), seeds)
    whole = load_dqn(path, "purejaxrl_dqn_whole")
    whole.jax = _Over(jax, tree_map=jax.tree.map)
    one = jax.jit(jax.vmap(whole.make_train(dict(config))))(rngs)["runner_state"][0].params
    start, advance = in_parts(load_dqn(path), config, steps // config["NUM_ENVS"] // parts)
    state = jax.jit(jax.vmap(start))(rngs)
    advance_all = jax.jit(jax.vmap(advance))
    for _ in range(parts):
        state = advance_all(rngs, state)
    pairs = list(zip(jax.tree.leaves(one), jax.tree.leaves(state[0].params), strict=True))
    return {"steps": steps, "parts": parts, "seeds": seeds,
            "updates": int(np.asarray(state[0].n_updates)[0]),
            "same_bits": all(np.array_equal(a, b) for a, b in pairs),
            "max_abs_difference": max(float(np.abs(np.asarray(a) - np.asarray(b)).max())
                                      for a, b in pairs)}


def purejaxrl_dqn(request: dict) -> None:
    import gymnax
    import jax
    import jax.numpy as jnp

    module = load_dqn(request["path"])
    config = dict(PUREJAXRL_MAIN, ENV_NAME=request["env"], TOTAL_TIMESTEPS=request["steps"])
    evals, episodes = request["evals"], request["eval_episodes"]
    part = request["steps"] // config["NUM_ENVS"] // evals
    start, advance = in_parts(module, config, part)

    env, params = gymnax.make(request["env"])
    network = module.QNetwork(action_dim=env.action_space(params).n)
    horizon = params.max_steps_in_episode

    def episode(weights, key):
        obs, state = env.reset(key, params)

        def step(carry, _):
            obs, state, key, total, alive = carry
            key, key_step = jax.random.split(key)
            action = jnp.argmax(network.apply(weights, obs.reshape(-1)))
            out = env.step(key_step, state, action, params)  # gymnax 0.0.x: 5 values, 1.x: 6
            done = out[3] if len(out) == 5 else out[3] | out[4]
            return (out[0], out[1], key, total + out[2] * alive, alive & ~done), None

        carry, _ = jax.lax.scan(step, (obs, state, key, jnp.float32(0.0), jnp.bool_(True)),
                                None, horizon)
        return carry[3]

    def evaluate(weights, key):
        return jax.vmap(episode, (None, 0))(weights, jax.random.split(key, episodes)).mean()

    seeds = request["seeds"]
    rngs = jax.random.split(jax.random.PRNGKey(0), seeds)
    state = jax.jit(jax.vmap(start))(rngs)
    advance_all = jax.jit(jax.vmap(advance))
    evaluate_all = jax.jit(jax.vmap(evaluate))
    for index in range(evals):
        state = advance_all(rngs, state)
        returns = evaluate_all(state[0].params, jax.random.split(jax.random.PRNGKey(index + 1),
                                                                 seeds))
        for seed, value in enumerate(jax.device_get(returns)):
            emit((index + 1) * part * config["NUM_ENVS"], seed, value)


def sb3_dqn(request: dict) -> None:
    import gymnasium as gym
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy

    if request["threads"] == "one":
        torch.set_num_threads(1)
    settings = dict(SB3_ZOO[request["env"]])
    net_arch = settings.pop("net_arch")
    every = request["steps"] // request["evals"]

    class Evaluate(BaseCallback):
        def __init__(self, seed: int, env):
            super().__init__()
            self.seed, self.env = seed, env

        def _on_step(self) -> bool:
            if self.num_timesteps % every == 0:
                mean, _ = evaluate_policy(self.model, self.env, deterministic=True,
                                          n_eval_episodes=request["eval_episodes"])
                emit(self.num_timesteps, self.seed, mean)
                return mean < request["target"]  # a seed at the target stops: the next starts
            return True

    for seed in range(request["seeds"]):
        model = DQN("MlpPolicy", gym.make(request["env"]), seed=seed, device="cpu",
                    policy_kwargs={"net_arch": net_arch}, **settings)
        eval_env = gym.make(request["env"])
        eval_env.reset(seed=10_000 + seed)
        model.learn(total_timesteps=request["steps"], callback=Evaluate(seed, eval_env))


SYSTEMS = {"purejaxql-pqn": purejaxql_pqn, "purejaxrl-dqn": purejaxrl_dqn, "sb3-dqn": sb3_dqn}


def main(request: dict) -> None:
    if request["threads"] == "one" and request["system"] != "sb3-dqn":
        _module("npvdqn_threads", THREADS).one_xla_thread()
    SYSTEMS[request["system"]](request)


if __name__ == "__main__":
    if sys.argv[1] == "--check-parts":  # PJR_VENV/bin/python ... --check-parts PATH/dqn.py
        print(json.dumps(check_parts(sys.argv[2])))
    else:
        main(json.loads(sys.argv[1]))
