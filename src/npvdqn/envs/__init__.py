"""The two test beds as pure JAX environments, a lookup by name, and a Gymnasium front end.

gymnax environments and other JAX ones (``register_jax_env``) go through ``gymnax_adapter``,
whose docstring gives the environment protocol the trainer runs; ``registry`` holds every
environment name npvdqn knows.

Importing this package registers the Gymnasium id ``npvdqn/PatrolGrid-v0``.
"""

import gymnasium

from npvdqn.envs.cartpole import CartPole, CartPoleParams, CartPoleState
from npvdqn.envs.gridworld import (
    PatrolGrid,
    PatrolGridParams,
    PatrolGridState,
    discounted_optimal_return,
    optimal_return,
    random_policy_return,
)
from npvdqn.envs.gymnasium_wrapper import GymnasiumEnv, PatrolGridGymnasium
from npvdqn.envs.gymnax_adapter import GymnaxEnv
from npvdqn.envs.registry import BUILTIN_ENVS, register_jax_env

__all__ = [
    "CartPole",
    "CartPoleParams",
    "CartPoleState",
    "GymnasiumEnv",
    "GymnaxEnv",
    "PatrolGrid",
    "PatrolGridGymnasium",
    "PatrolGridParams",
    "PatrolGridState",
    "discounted_optimal_return",
    "make_env",
    "optimal_return",
    "random_policy_return",
    "register_jax_env",
]

_ENVS = dict(zip(BUILTIN_ENVS, (CartPole, PatrolGrid), strict=True))

PATROL_GRID_ID = "npvdqn/PatrolGrid-v0"


def make_env(name: str):
    """Returns ``(env, env.default_params())`` for a built-in bed (``BUILTIN_ENVS``)."""
    if name not in _ENVS:
        raise ValueError(f"unknown environment {name!r}; allowed values: {sorted(_ENVS)}")
    env = _ENVS[name]()
    return env, env.default_params()


# A reload of this module would otherwise register the id twice, which Gymnasium warns about.
if PATROL_GRID_ID not in gymnasium.registry:
    gymnasium.register(
        id=PATROL_GRID_ID,
        entry_point="npvdqn.envs.gymnasium_wrapper:PatrolGridGymnasium",
        kwargs={"half_width": 3, "num_goals": 20, "max_steps": 1000},
    )
