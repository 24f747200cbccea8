"""A saved agent as a policy: `policy = npvdqn.load_agent(DIR)`, then `action = policy(obs)`.

The policy is greedy (ε = 0) and NPV-DQN keeps its selector, exactly as in the trainer's
evaluations: the selector may draw (Q' is taken with probability P), so an action depends on
a key; without one the policy uses a fixed key, and the same observation always gives the same
action. `greedy_episodes` and `greedy_rollout` play whole greedy episodes with the runners' one
greedy-episode loop (`npvdqn.runners.greedy`), for `npvdqn eval` and `npvdqn render`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.errors import CheckpointError
from npvdqn.io import checkpoint
from npvdqn.runners import Runner
from npvdqn.runners.greedy import GreedyCarry, greedy_act


class Policy:
    """The greedy policy of one seed of a saved run; call it on an observation [D] or [N, D]."""

    def __init__(self, runner: Runner, params: Any, seed_index: int):
        self.runner = runner  # the one its checkpoint was loaded with: it plays the episodes
        self.config = config = runner.config
        self.params = params
        self.seed_index = seed_index
        self.seed = config.seed_list[seed_index]
        found = runner.spaces
        self.num_actions, self.action_start = found.num_actions, found.action_start
        self.observation_shape = found.env_obs_shape
        greedy = greedy_act(config, self.num_actions)  # the run's member's, DQN's or not

        def act(key, params, obs):
            return greedy(key, params, obs, 0.0)[0]

        self._act = jax.jit(act)
        self._act_batch = jax.jit(jax.vmap(act, in_axes=(0, None, 0)))

    def __call__(self, obs, key: jax.Array | None = None) -> int | np.ndarray:
        """The action for `obs` [D] (an int), or one per row of `obs` [N, D] (an int array), as
        the env takes it (a Gymnasium Discrete(n, start) space's start included)."""
        obs = jnp.asarray(obs, jnp.float32)
        key = jax.random.key(0) if key is None else key
        if obs.shape == self.observation_shape:
            return int(self._act(key, self.params, obs.reshape(-1))) + self.action_start
        if obs.shape[1:] == self.observation_shape:
            keys = jax.random.split(key, obs.shape[0])
            flat = obs.reshape(obs.shape[0], -1)
            return np.asarray(self._act_batch(keys, self.params, flat)) + self.action_start
        raise ValueError(f"observation of shape {tuple(obs.shape)}: expected "
                         f"{self.observation_shape} or (N, *{self.observation_shape})")


def load_agent(path: str | Path, seed_index: int = 0) -> Policy:
    """The greedy policy of seed `seed_index` (0-based) of the run saved in folder `path`."""
    saved, runner = checkpoint.load_with_runner(path, with_outputs=False)
    seeds = saved.config.seeds
    if isinstance(seed_index, bool) or not 0 <= seed_index < seeds:
        raise CheckpointError(f"invalid seed_index={seed_index!r}: the run has "
                              f"{seeds} seed(s), 0 to {seeds - 1}")
    params = jax.tree.map(lambda x: x[seed_index], saved.runners.learner.agent.params)
    return Policy(runner, params, seed_index)


def greedy_episodes(policy: Policy, *, episodes: int, seed: int = 0) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """Returns and lengths of `episodes` greedy episodes, their keys drawn from `seed` (a
    `gymnasium:` run's play on the host, the others in one compiled program)."""
    return policy.runner.greedy_episodes(policy.params, episodes=episodes, seed=seed)


def greedy_rollout(policy: Policy, *, seed: int = 0) -> GreedyCarry:
    """One recorded greedy episode of `policy` (a JAX environment's), its reset and selector
    draws from `seed`: `trace` holds its states, actions and rewards up to `length`;
    ConfigError for a `gymnasium:` run, whose environment states are not recorded."""
    return policy.runner.greedy_rollout(policy.params, seed=seed)
