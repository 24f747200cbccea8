"""A saved agent as a policy: `policy = npvdqn.load_agent(DIR)`, then `action = policy(obs)`.

The policy is greedy (ε = 0) and NPV-DQN keeps its selector, exactly as in the trainer's
evaluations: the selector may draw (Q' is taken with probability P), so an action depends on
a key; without one the policy uses a fixed key, and the same observation always gives the same
action. `greedy_rollout` plays whole greedy episodes in one compiled program, for
`npvdqn eval` and `npvdqn render`; a `gymnasium:` run's episodes are played on the host
(`host.greedy_episodes`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from npvdqn import checkpoint, host
from npvdqn.agent import make_agent
from npvdqn.config import Config
from npvdqn.trainer import env_for


class Rollout(NamedTuple):
    """One greedy episode; arrays are padded to the step limit, valid up to `length`."""

    env_states: Any  # [max_steps + 1, ...]: the state before each step, then the last one
    actions: jax.Array  # [max_steps] int32
    rewards: jax.Array  # [max_steps] float32, 0 after the episode ended
    episode_return: jax.Array  # float32
    length: jax.Array  # int32


class Policy:
    """The greedy policy of one seed of a saved run; call it on an observation [D] or [N, D]."""

    def __init__(self, config: Config, params: Any, seed_index: int):
        self.config = config
        self.params = params
        self.seed_index = seed_index
        self.seed = config.seed_list[seed_index]
        if config.on_host:  # a gymnasium: env: the agent sees flat observations
            found = host.spaces(config)
            self.num_actions, self.action_start = found.num_actions, found.action_start
            self.observation_shape = found.env_obs_shape
        else:
            env, env_params = env_for(config)
            self.num_actions = env.num_actions(env_params)
            self.observation_shape = tuple(env.observation_shape(env_params))
            self.action_start = 0
        agent = make_agent(config, self.num_actions)

        def act(key, params, obs):
            return agent.act(key, params, obs, 0.0)[0]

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
    saved = checkpoint.load(path, with_outputs=False)
    seeds = saved.config.seeds
    if isinstance(seed_index, bool) or not 0 <= seed_index < seeds:
        raise checkpoint.CheckpointError(f"invalid seed_index={seed_index!r}: the run has "
                                         f"{seeds} seed(s), 0 to {seeds - 1}")
    agent = saved.runners.state.agent if saved.config.on_host else saved.runners.agent
    params = jax.tree.map(lambda x: x[seed_index], agent.params)
    return Policy(saved.config, params, seed_index)


def make_rollout(config: Config):
    """`rollout(params, key) -> Rollout`: one greedy episode from a reset drawn with `key`."""
    env, env_params = env_for(config)
    agent = make_agent(config, env.num_actions(env_params))
    max_steps = int(env_params.max_steps)

    def rollout(params, key) -> Rollout:
        reset_key, key = jax.random.split(key)
        obs, state = env.reset(reset_key, env_params)

        def step(carry, step_key):
            obs, state, done = carry
            act_key, env_key = jax.random.split(step_key)
            action = agent.act(act_key, params, obs, 0.0)[0]
            next_obs, next_state, reward, terminated, truncated = env.step(
                env_key, state, action, env_params)
            # After the end the state is frozen, so the padded tail repeats the last state.
            next_state = jax.tree.map(lambda new, old: jnp.where(done, old, new), next_state,
                                      state)
            next_obs = jnp.where(done, obs, next_obs)
            reward = jnp.where(done, 0.0, reward)
            return (next_obs, next_state, done | terminated | truncated), (
                next_state, action, reward, ~done)

        _, (states, actions, rewards, alive) = jax.lax.scan(
            step, (obs, state, jnp.bool_(False)), jax.random.split(key, max_steps))
        states = jax.tree.map(lambda first, rest: jnp.concatenate([first[None], rest]), state,
                              states)
        return Rollout(states, actions, rewards, rewards.sum(), alive.sum().astype(jnp.int32))

    return rollout


def greedy_rollout(policy: Policy, *, seed: int = 0) -> Rollout:
    """One greedy episode of `policy`, its reset and selector draws from `seed` (numpy)."""
    rollout = jax.jit(make_rollout(policy.config))
    return jax.device_get(rollout(policy.params, jax.random.key(seed)))


def greedy_episodes(policy: Policy, *, episodes: int, seed: int = 0) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """Returns and lengths of `episodes` greedy episodes, their keys drawn from `seed` (a
    `gymnasium:` run's play on the host, the others in one compiled program)."""
    if policy.config.on_host:
        return host.greedy_episodes(policy.config, policy._act_batch, policy.params,
                                    episodes=episodes, seed=seed)
    keys = jax.random.split(jax.random.key(seed), episodes)
    rollouts = jax.jit(jax.vmap(make_rollout(policy.config), in_axes=(None, 0)))(
        policy.params, keys)
    return np.asarray(rollouts.episode_return), np.asarray(rollouts.length)
