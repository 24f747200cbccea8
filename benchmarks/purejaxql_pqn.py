"""purejaxql's PQN (`pqn_gymnax.py` with its `pqn_cartpole.yaml`) trained once, in its own
Python: `benchmarks/pqn_vs_purejaxql.py` runs

    PURE_JAXQL_PYTHON benchmarks/purejaxql_pqn.py REQUEST_JSON

REQUEST_JSON: {"path": a copy of the purejaxql repository, "env": a gymnax id, "steps",
"seeds", "seed"}. The config is the one hydra composes for `python purejaxql/pqn_gymnax.py
+alg=pqn_cartpole` (config.yaml with the alg's keys on top, as `single_run` merges them), with
the environment, `TOTAL_TIMESTEPS` and `TOTAL_TIMESTEPS_DECAY` (both `steps`), `NUM_SEEDS` and
`SEED` set, and wandb off. Prints one JSON line: {"steps": [S's env steps at each test],
"returns": [seed][test] the mean greedy return of purejaxql's own test (TEST_NUM_ENVS
environments, `TEST_NUM_STEPS` steps, the mean over the episodes they finish), "config"}.

This file imports the standard library, JAX and what the script imports (omegaconf, gymnax,
flax, optax, chex, hydra, wandb, safetensors); never npvdqn, which that Python need not have.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import jax
import numpy as np
from omegaconf import OmegaConf


def purejaxql_config(path: Path, *, env: str, steps: int, seeds: int, seed: int) -> dict:
    base = OmegaConf.to_container(OmegaConf.load(path / "purejaxql/config/config.yaml"))
    alg = OmegaConf.to_container(OmegaConf.load(path / "purejaxql/config/alg/pqn_cartpole.yaml"))
    base.pop("defaults", None)
    config = {**base, "alg": {**base.get("alg", {}), **alg}}
    config = {**config, **config["alg"]}  # single_run's merge
    config.update(ENV_NAME=env, TOTAL_TIMESTEPS=steps, TOTAL_TIMESTEPS_DECAY=steps,
                  NUM_SEEDS=seeds, SEED=seed, WANDB_MODE="disabled")
    return config


def main(request: dict) -> dict:
    path = Path(request["path"])
    config = purejaxql_config(path, env=request["env"], steps=request["steps"],
                              seeds=request["seeds"], seed=request["seed"])
    spec = importlib.util.spec_from_file_location("pqn_gymnax", path / "purejaxql/pqn_gymnax.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rngs = jax.random.split(jax.random.PRNGKey(config["SEED"]), config["NUM_SEEDS"])
    outs = jax.block_until_ready(jax.jit(jax.vmap(module.make_train(config)))(rngs))
    metrics = outs["metrics"]
    interval = int(config["NUM_UPDATES"] * config["TEST_INTERVAL"])
    updates = np.asarray(metrics["update_steps"])[0]  # [U]: 1, 2, …
    tested = updates % interval == 0  # the updates after which the test ran (pqn_gymnax.py)
    returns = np.asarray(metrics["test/returned_episode_returns"])[:, tested]
    steps = np.asarray(metrics["env_step"])[0, tested]
    return {"steps": steps.tolist(), "returns": returns.tolist(),
            "config": {k: v for k, v in config.items() if k != "alg"}}


if __name__ == "__main__":
    print(json.dumps(main(json.loads(sys.argv[1]))))
