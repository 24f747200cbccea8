"""The config's JAX environment: what a compiled run steps, and what render and the study's
random scores play (`npvdqn.runners.env_for`)."""

from __future__ import annotations

from typing import Any

from npvdqn.config import Config
from npvdqn.envs import make_env
from npvdqn.envs.registry import BUILTIN_ENVS, make_jax_env


def env_for(config: Config) -> tuple[Any, Any]:
    """The config's JAX environment and its parameters (the gridworld's from the grid_* fields,
    `config.grid_params`); ConfigError if there is none of that name.

    `gymnax:ID`, `toytext:ID` and names registered with `npvdqn.envs.register_jax_env` go
    through `npvdqn.envs.registry`; `gymnasium:` environments are not JAX ones (see `host.py`).
    """
    if config.env not in BUILTIN_ENVS:
        return make_jax_env(config.env)
    env, env_params = make_env(config.env)
    return env, config.grid_params if config.env == "gridworld" else env_params
