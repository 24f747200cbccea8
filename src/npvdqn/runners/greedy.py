"""The one greedy-episode loop: in-training evaluation, `npvdqn eval`, render and `load_agent`.

A greedy episode takes ε = 0 and NPV-DQN keeps its selector, which may draw (Q' acts with
probability P), so an episode depends on a key: `reset_key, key = split(key)` resets the
environment, then every step draws `key, act_key, step_key = split(key, 3)` (`greedy_action`).
The compiled loop (`play_greedy`, a `lax.while_loop` that stops at the episode's end or its
step limit) and the host loop (`npvdqn.runners.host`, Gymnasium envs) draw the same keys, so a
deterministic environment gives the same greedy episode in both.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from npvdqn.config import Config
from npvdqn.core.agent import make_agent
from npvdqn.core.rollout_members import rollout_member

Act = Callable[..., tuple[jax.Array, jax.Array, jax.Array]]  # (key, params, obs, ε) -> Action


def greedy_act(config: Config, num_actions: int) -> Act:
    """The config's greedy `act`, chosen once: the Q-agent's selector at ε = 0, or an
    rollout learner's (`config.on_rollouts`): PPO's modes under its selector, PQN's heads
    under NPV-DQN's selector at ε = 0."""
    if config.on_rollouts:
        return rollout_member(config, num_actions).act
    return make_agent(config, num_actions).act


class Trace(NamedTuple):
    """A recorded episode (for render); valid up to the episode's length."""

    env_states: Any  # [max_steps + 1, ...]: the state before each step, then the last one
    actions: jax.Array  # [max_steps] int32
    rewards: jax.Array  # [max_steps] float32


class GreedyCarry(NamedTuple):
    """The loop's state, and its result once the episode has ended."""

    obs: jax.Array  # [D]
    env_state: Any
    key: jax.Array
    episode_return: jax.Array  # float32
    length: jax.Array  # int32
    done: jax.Array  # bool
    trace: Trace | None  # None unless recording


def split_reset_key(key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(reset key, the episode's key for its steps)."""
    reset_key, key = jax.random.split(key)
    return reset_key, key


def greedy_action(act: Act, params, key: jax.Array, obs: jax.Array
                  ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One greedy step's draws and action: (next key, action, env step key)."""
    key, act_key, step_key = jax.random.split(key, 3)
    return key, act(act_key, params, obs, 0.0)[0], step_key


def _empty_trace(env_state, max_steps: int) -> Trace:
    states = jax.tree.map(lambda x: jnp.zeros((max_steps + 1, *x.shape), x.dtype).at[0].set(x),
                          env_state)
    return Trace(states, jnp.zeros((max_steps,), jnp.int32), jnp.zeros((max_steps,), jnp.float32))


def _traced(trace: Trace, t, env_state, action, reward) -> Trace:
    states = jax.tree.map(lambda buf, x: buf.at[t + 1].set(x), trace.env_states, env_state)
    return Trace(states, trace.actions.at[t].set(action), trace.rewards.at[t].set(reward))


def play_greedy(env, env_params, act: Act, params, key: jax.Array, *,
                record: bool = False) -> GreedyCarry:
    """One greedy episode of a JAX environment, cut at `env_params.max_steps`; with `record`,
    its states, actions and rewards in `trace`."""
    max_steps = int(env_params.max_steps)
    reset_key, key = split_reset_key(key)
    obs, env_state = env.reset(reset_key, env_params)
    trace = _empty_trace(env_state, max_steps) if record else None

    def running(c: GreedyCarry):
        return ~c.done & (c.length < max_steps)

    def body(c: GreedyCarry) -> GreedyCarry:
        key, action, step_key = greedy_action(act, params, c.key, c.obs)
        obs, env_state, reward, terminated, truncated = env.step(step_key, c.env_state, action,
                                                                 env_params)
        trace = None if c.trace is None else _traced(c.trace, c.length, env_state, action,
                                                     reward)
        return GreedyCarry(obs, env_state, key, c.episode_return + reward, c.length + 1,
                           terminated | truncated, trace)

    start = GreedyCarry(obs, env_state, key, jnp.float32(0), jnp.int32(0), jnp.bool_(False),
                        trace)
    return jax.lax.while_loop(running, body, start)


def random_episodes(env, env_params, key: jax.Array, episodes: int
                    ) -> tuple[jax.Array, jax.Array]:
    """Undiscounted returns and lengths of `episodes` episodes of the uniform random policy
    (the study's "random" score), drawn with the greedy loop's keys and step limit;
    ([episodes] float32, [episodes] int32)."""
    num_actions = env.num_actions(env_params)

    def act(act_key, params, obs, epsilon):
        action = jax.random.randint(act_key, (), 0, num_actions)
        return action, jnp.int32(0), jnp.bool_(False)

    def one(episode_key):
        end = play_greedy(env, env_params, act, None, episode_key)
        return end.episode_return, end.length

    return jax.jit(jax.vmap(one))(jax.random.split(key, episodes))


def random_returns(env, env_params, key: jax.Array, episodes: int) -> jax.Array:
    """The returns of `random_episodes`; [episodes] float32."""
    return random_episodes(env, env_params, key, episodes)[0]
