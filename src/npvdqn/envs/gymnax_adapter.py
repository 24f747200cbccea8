"""gymnax environments, and any other JAX environment, behind the trainer's environment protocol.

The compiled trainer runs any object with these methods (see `npvdqn.envs.cartpole`)::

    default_params() -> params            # params.max_steps: the episode's step limit (int)
    num_actions(params) -> int            # Discrete actions 0 … n-1
    observation_shape(params) -> (D,)     # float32 vector observations
    reset(key, params) -> (obs, state)
    step(key, state, action, params) -> (obs, state, reward, terminated, truncated)

`step` must not reset itself and must return the true next observation; `terminated` is a real
end of the episode (no bootstrap), `truncated` a time limit (the target bootstraps through it).

`--env gymnax:ID` wraps `gymnax.make(ID)` in `GymnaxEnv` (needs the `gymnax` extra);
`gymnax:ID(name=value, ...)` passes constructor arguments (numbers, true/false), as in
`gymnax:DiscountingChain-bsuite(mapping_seed=2)`, so a run folder's config.json names the
environment in full. gymnax's own `step` auto-resets and merges the time limit into `done`; the
adapter calls `step_env` instead and splits `done`: `terminated` is the env's `is_terminal` with
the step limit lifted, `truncated` is "time >= max_steps_in_episode" on a step that did not
terminate (the patrol gridworld's convention). Observations are flattened to float32 vectors:
MinAtar's 10×10×C grids reach the MLP as 100·C inputs, as PureJaxRL's MinAtar baselines
flatten them (npvdqn has no convolutional network); environments whose actions are not
`Discrete` or whose observations are not a `Box` are refused.

Environments of another JAX library: write a small class with the five methods above (as
`GymnaxEnv` does for gymnax) and register it by name (`npvdqn.envs.registry`).
"""

from __future__ import annotations

import importlib.util
import inspect
import math
import re
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from npvdqn.errors import ConfigError

GYMNAX_PREFIX = "gymnax:"
SUPPORTED = "supported: Discrete actions and Box observations (flattened to vectors)"
# `ID` or `ID(name=value, ...)`: the id, then optional constructor arguments.
_ID_WITH_ARGUMENTS = re.compile(r"(?P<id>[^()]+?)(?:\((?P<args>[^()]*)\))?")
_ARGUMENT = re.compile(r"\s*(?P<name>[A-Za-z_][A-Za-z0-9_]*)\s*=\s*(?P<value>[^,=\s]+)\s*")
# The step limit used to ask an env's is_terminal about its own terminal condition alone.
_NO_TIME_LIMIT = 2**31 - 1

@struct.dataclass
class GymnaxParams:
    """A gymnax env's params, with the step limit under the name the trainer reads."""

    env_params: Any

    @property
    def max_steps(self) -> int:
        return int(self.env_params.max_steps_in_episode)


class GymnaxEnv:
    """A gymnax environment with the trainer's protocol: no auto-reset, termination and
    truncation apart, flat float32 observations."""

    def __init__(self, env: Any, env_params: Any, name: str = "gymnax env"):
        action_space = env.action_space(env_params)
        if type(action_space).__name__ != "Discrete":
            raise ConfigError("env", name, f"its action space is {type(action_space).__name__}; "
                                           + SUPPORTED)
        obs_space = env.observation_space(env_params)
        if type(obs_space).__name__ != "Box":
            raise ConfigError("env", name, f"its observations are {type(obs_space).__name__}; "
                                           + SUPPORTED)
        if not hasattr(env_params, "max_steps_in_episode"):
            raise ConfigError("env", name, "its params have no max_steps_in_episode")
        self.env = env
        self.env_params = env_params
        self._num_actions = int(action_space.n)
        self._obs_size = math.prod(obs_space.shape)

    def default_params(self) -> GymnaxParams:
        return GymnaxParams(self.env_params)

    def num_actions(self, params: GymnaxParams) -> int:
        return self._num_actions

    def observation_shape(self, params: GymnaxParams) -> tuple[int, ...]:
        return (self._obs_size,)

    def reset(self, key: jax.Array, params: GymnaxParams) -> tuple[jax.Array, Any]:
        obs, state = self.env.reset_env(key, params.env_params)
        return _flat(obs), state

    def step(self, key: jax.Array, state: Any, action: jax.Array, params: GymnaxParams):
        """`step_env` (no reset); `done` split into (terminated, truncated)."""
        p = params.env_params
        obs, next_state, reward, done, _ = self.env.step_env(key, state, action, p)
        own_terminal = self.env.is_terminal(next_state,
                                            p.replace(max_steps_in_episode=_NO_TIME_LIMIT))
        time_up = next_state.time >= p.max_steps_in_episode
        # A `done` that is neither the time limit nor is_terminal's own condition still ends
        # the episode for real.
        terminated = jnp.asarray(own_terminal | (done & ~time_up), bool)
        truncated = jnp.asarray(time_up & ~terminated, bool)
        return _flat(obs), next_state, jnp.asarray(reward, jnp.float32), terminated, truncated


def _flat(obs: jax.Array) -> jax.Array:
    return jnp.reshape(obs, (-1,)).astype(jnp.float32)


def import_gymnax(name: str = GYMNAX_PREFIX + "ID"):
    """The gymnax module; ConfigError saying whether it is absent or installed but broken."""
    if importlib.util.find_spec("gymnax") is None:
        raise ConfigError("env", name, "gymnax is not installed: pip install 'npvdqn[gymnax]'")
    try:
        import gymnax
    except Exception as error:  # noqa: BLE001 (any failure of an installed package's import)
        raise ConfigError("env", name, f"gymnax is installed but fails to import "
                          f"({type(error).__name__}: {error}); reinstall it with "
                          "pip install 'npvdqn[gymnax]'") from error
    return gymnax


def parse_gymnax_id(spec: str, prefix: str = GYMNAX_PREFIX
                    ) -> tuple[str, dict[str, int | float | bool]]:
    """`"ID(a=1, b=true)"` -> `("ID", {"a": 1, "b": True})`; ConfigError naming the env
    (`prefix` + spec) if the arguments are not `name=value` pairs of numbers or true/false."""
    name = prefix + spec
    match = _ID_WITH_ARGUMENTS.fullmatch(spec)
    if match is None:
        raise ConfigError("env", name, f"give {prefix}ID or {prefix}ID(name=value, ...)")
    arguments: dict[str, int | float | bool] = {}
    listed = (match["args"] or "").strip()
    for item in listed.split(",") if listed else []:
        pair = _ARGUMENT.fullmatch(item)
        value = _number(pair["value"]) if pair else None
        if value is None:
            raise ConfigError("env", name, f"bad argument {item.strip()!r}: give name=value, "
                                           "the value a number or true/false")
        arguments[pair["name"]] = value
    return match["id"].strip(), arguments


INT32_RANGE = (-(2**31), 2**31 - 1)  # what the compiled program holds of an integer


def _check_argument(name: str, key: str, value: int | float | bool, default) -> None:
    """A constructor argument of the type of its default (true/false for a flag, a number
    for a number; an integer within int32, a finite float); ConfigError otherwise."""
    number = isinstance(default, int | float) and not isinstance(default, bool)
    if isinstance(default, bool) and not isinstance(value, bool):
        raise ConfigError("env", name, f"argument {key}={value!r}: give true or false")
    if number and isinstance(value, bool):
        raise ConfigError("env", name, f"argument {key}={str(value).lower()}: give a number "
                                       f"like its default {default!r}, not true/false")
    if isinstance(default, int) and not isinstance(default, bool) and isinstance(value, float):
        raise ConfigError("env", name, f"argument {key}={value!r}: give an integer like its "
                                       f"default {default!r}")
    if isinstance(value, int) and not isinstance(value, bool) and not (
            INT32_RANGE[0] <= value <= INT32_RANGE[1]):
        raise ConfigError("env", name, f"argument {key}={value}: must be within int32 "
                                       f"({INT32_RANGE[0]:,} to {INT32_RANGE[1]:,})")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError("env", name, f"argument {key}={value}: must be a finite number")


def _number(text: str) -> int | float | bool | None:
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return None


def make_gymnax_env(spec: str) -> tuple[GymnaxEnv, GymnaxParams]:
    """`gymnax.make(ID, **arguments)` of `ID` or `ID(name=value, ...)` behind the trainer's
    protocol; ConfigError if it cannot be run."""
    name = GYMNAX_PREFIX + spec
    env_id, arguments = parse_gymnax_id(spec)
    gymnax = import_gymnax(name)
    if env_id not in gymnax.registered_envs:
        known = ", ".join(gymnax.registered_envs)
        raise ConfigError("env", name, f"not a gymnax id; known: {known}")
    if arguments:
        env_class = type(gymnax.make(env_id)[0])
        parameters = {p: v for p, v in inspect.signature(env_class).parameters.items()
                      if p != "self"}
        unknown = sorted(set(arguments) - set(parameters))
        if unknown:
            raise ConfigError("env", name, f"{env_id} takes no argument {unknown[0]!r}; it "
                                           f"takes: {', '.join(parameters) or 'none'}")
        for key, value in arguments.items():
            _check_argument(name, key, value, parameters[key].default)
    try:
        env, env_params = gymnax.make(env_id, **arguments)
    except (OverflowError, TypeError, ValueError) as error:
        raise ConfigError("env", name, f"gymnax cannot build {env_id} with these arguments "
                                       f"({type(error).__name__}: {error})") from None
    adapter = GymnaxEnv(env, env_params, name)
    return adapter, adapter.default_params()
