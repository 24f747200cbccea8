"""Every environment name npvdqn knows, defined once: the built-in beds, the prefixes of users'
environments, and JAX environments registered by name.

    import npvdqn
    npvdqn.envs.register_jax_env("myenv", lambda: (MyEnv(), MyEnv().default_params()))
    npvdqn.train(npvdqn.Config(env="myenv"))

`MyEnv` has the five methods of the protocol in `npvdqn.envs.gymnax_adapter`. For the CLI
(`npvdqn train --env myenv`), expose the same factory as an entry point of the group
`npvdqn.envs` in your package's metadata (`myenv = "mypkg.envs:make_myenv"`).

A Config checks only the syntax of a name (`check_env_name`); whether a registered name exists
is asked when a run starts (`make_jax_env`), so a run folder of a user's environment still
reads back in a process that has not registered it.
"""

from __future__ import annotations

import importlib.metadata
import re
from collections.abc import Callable
from typing import Any

from npvdqn.envs.gymnax_adapter import GYMNAX_PREFIX, make_gymnax_env
from npvdqn.envs.toytext import TOYTEXT_PREFIX, make_toytext_env
from npvdqn.errors import ConfigError

BUILTIN_ENVS = ("cartpole", "gridworld")
GYMNASIUM_PREFIX = "gymnasium:"
EXTERNAL_PREFIXES = (GYMNASIUM_PREFIX, GYMNAX_PREFIX, TOYTEXT_PREFIX)
ENTRY_POINT_GROUP = "npvdqn.envs"
# A registered name: no prefix, so no ':'; letters, digits and -_./ as in Gymnasium's ids.
_REGISTERED_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_./-]*")
ALLOWED = (f"allowed: {', '.join(BUILTIN_ENVS)}, {', '.join(p + 'ID' for p in EXTERNAL_PREFIXES)}"
           " or a name registered with npvdqn.envs.register_jax_env")

_REGISTRY: dict[str, Callable[[], tuple[Any, Any]]] = {}


def check_env_name(name: object) -> None:
    """ConfigError unless `name` is a built-in bed, a prefixed id or a possible registered
    name (its existence is checked when the run starts)."""
    ok = isinstance(name, str) and (
        name in BUILTIN_ENVS
        or any(name.startswith(p) and len(name) > len(p) for p in EXTERNAL_PREFIXES)
        or _REGISTERED_NAME.fullmatch(name) is not None)
    if not ok:
        raise ConfigError("env", name, ALLOWED)


def register_jax_env(name: str, factory: Callable[[], tuple[Any, Any]]) -> None:
    """Make `Config(env=name)` run `factory()`'s `(env, params)` (the protocol of
    `npvdqn.envs.gymnax_adapter`)."""
    if name in BUILTIN_ENVS or _REGISTERED_NAME.fullmatch(name) is None:
        raise ValueError(f"cannot register {name!r}: built-in names and names with ':' are "
                         "taken; use letters, digits and -_./")
    _REGISTRY[name] = factory


def jax_env_names() -> list[str]:
    """Registered JAX environments: by `register_jax_env`, then by entry point."""
    entry_points = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    return sorted(set(_REGISTRY) | {ep.name for ep in entry_points})


def make_jax_env(name: str) -> tuple[Any, Any]:
    """`(env, params)` for `gymnax:ID`, `toytext:ID` or a registered name; ConfigError if
    there is none."""
    if name.startswith(GYMNAX_PREFIX):
        return make_gymnax_env(name.removeprefix(GYMNAX_PREFIX))
    if name.startswith(TOYTEXT_PREFIX):
        return make_toytext_env(name.removeprefix(TOYTEXT_PREFIX))
    if name.startswith(GYMNASIUM_PREFIX):
        raise ConfigError("env", name, "a gymnasium: env steps on the host, outside any "
                          "compiled program, so it has no JAX train function; train it with "
                          "npvdqn.train; JAX envs are: cartpole, gridworld, gymnax:ID, "
                          "toytext:ID or a name registered with npvdqn.envs.register_jax_env")
    if name in _REGISTRY:
        return _REGISTRY[name]()
    for entry_point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP, name=name):
        return entry_point.load()()
    raise ConfigError("env", name, "not a registered JAX environment in this process; "
                      + ALLOWED)
