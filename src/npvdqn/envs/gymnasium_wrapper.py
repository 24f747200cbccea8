"""Gymnasium front end for the project's JAX environments, for users outside the trainer.

``GymnasiumEnv`` runs any of our gymnax-style environments one step at a time behind the
``gymnasium.Env`` API; ``PatrolGridGymnasium`` is the class behind the registered id
``npvdqn/PatrolGrid-v0``. ``make_quietly`` is ``gymnasium.make`` for the names users give
(``gymnasium:ID``, ``toytext:ID``).
"""

import warnings
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from npvdqn.envs.gridworld import PatrolGrid, PatrolGridParams, check_params


def make_quietly(env_id: str, **arguments) -> gymnasium.Env:
    """``gymnasium.make(env_id, **arguments)``, its warnings held until it succeeds: a name it
    refuses is then said in the caller's one line, without Gymnasium's warning about the same
    name before it (``Taxi-v3``: "out of date", then the error that v3 is deprecated)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gymnasium.make(env_id, **arguments)
    for warning in caught:
        warnings.warn_explicit(warning.message, warning.category, warning.filename,
                               warning.lineno)
    return env


class GymnasiumEnv(gymnasium.Env):
    """A JAX environment and its params behind the Gymnasium API.

    Args:
        env: an environment with ``reset(key, params)`` and ``step(key, state, action, params)``.
        params: its params; ``env.default_params()`` if None.
        observation_space: the Box the observations lie in; unbounded float32 of the env's
            observation shape if None.

    ``reset(seed=...)`` seeds Gymnasium's ``np_random``, from which every reset draws the JAX key
    for the episode, so one seed gives one sequence of episodes. ``step`` returns numpy float32
    observations, a float reward and bool ``terminated``/``truncated``; the time limit is the
    environment's own, so no ``TimeLimit`` wrapper is needed.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env, params=None, observation_space: spaces.Box | None = None):
        self.env = env
        self.params = env.default_params() if params is None else params
        self.action_space = spaces.Discrete(env.num_actions(self.params))
        if observation_space is None:
            shape = env.observation_shape(self.params)
            observation_space = spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)
        self.observation_space = observation_space
        # The params are closed over so that shapes and limits are compile-time constants.
        self._reset = jax.jit(lambda key: env.reset(key, self.params))
        self._step = jax.jit(lambda key, state, action: env.step(key, state, action, self.params))
        self._key = None
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._key = jax.random.key(int(self.np_random.integers(0, 2**31 - 1)))
        self._key, reset_key = jax.random.split(self._key)
        obs, self._state = self._reset(reset_key)
        return np.asarray(obs, dtype=np.float32), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be in {self.action_space}, got {action!r}")
        self._key, step_key = jax.random.split(self._key)
        obs, self._state, reward, terminated, truncated = self._step(
            step_key, self._state, jnp.int32(action)
        )
        return (
            np.asarray(obs, dtype=np.float32),
            float(reward),
            bool(terminated),
            bool(truncated),
            {},
        )


class PatrolGridGymnasium(GymnasiumEnv):
    """The patrol gridworld behind the Gymnasium API (the id ``npvdqn/PatrolGrid-v0``).

    Args:
        half_width: positions are integers in [-half_width, half_width] on both axes.
        num_goals: goals to collect before the episode terminates.
        max_steps: steps after which the episode is truncated.
    """

    def __init__(self, half_width: int = 3, num_goals: int = 20, max_steps: int = 1000):
        check_params(half_width, num_goals, max_steps)
        params = PatrolGridParams(half_width=half_width, num_goals=num_goals, max_steps=max_steps)
        # Observations are coordinates divided by the half-width, so they lie in [-1, 1].
        box = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        super().__init__(PatrolGrid(), params, observation_space=box)
