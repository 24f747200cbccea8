"""The compiled trainer: `make_train(config) -> train(keys)` runs all seeds of a run at once.

One `jax.jit` program holds everything: environment steps, acting with the NPV selector,
replay, gradient steps on Q (γ) and Q' (γ') from the same minibatch, target copies and the
greedy evaluations. The run is an outer `lax.scan` over evaluation periods, each an inner
`lax.scan` over `eval_every` environment steps followed by one evaluation. Seeds are a `vmap`
inside the step functions; the global step counter stays a scalar outside the `vmap`, so that
"learning has started" and "copy the targets now" are real branches, not selects.

DQN is the same program with one horizon (H = 1); NPV-DQN has two (H = 2, long first).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from npvdqn import replay
from npvdqn.agent import AgentState, UpdateMetrics, make_agent
from npvdqn.config import ENVS, Config
from npvdqn.envs import make_env
from npvdqn.envs.gymnax_adapter import make_jax_env


@flax.struct.dataclass
class EpisodeStats:
    """Running totals of the episode in progress."""

    ret: jax.Array  # float32
    length: jax.Array  # int32
    short_steps: jax.Array  # int32: steps that took Q''s action
    differ_steps: jax.Array  # int32: of those, steps where it differed from argmax Q


@flax.struct.dataclass
class RunnerState:
    """Everything one seed carries from step to step."""

    agent: AgentState
    buffer: replay.ReplayBuffer
    env_state: Any
    obs: jax.Array  # [D]
    episode: EpisodeStats
    key: jax.Array


class StepRecord(NamedTuple):
    """Per environment step; the episode fields are meaningful where `done`."""

    done: jax.Array  # bool: an episode ended at this step
    terminated: jax.Array  # bool: ...by a true termination (else truncation)
    episode_return: jax.Array  # float32
    episode_length: jax.Array  # int32
    episode_short_frac: jax.Array  # float32
    episode_differ_frac: jax.Array  # float32
    took_short: jax.Array  # bool: this step took Q''s action
    differed: jax.Array  # bool: ...and it differed from argmax Q


class TrainOutput(NamedTuple):
    """What `train` returns; every leaf has a leading seed axis."""

    steps: StepRecord  # [S, T]
    metrics: UpdateMetrics  # [S, T, ...]
    eval_returns: jax.Array  # [S, num_evals, eval_episodes]
    eval_lengths: jax.Array  # [S, num_evals, eval_episodes]
    final: RunnerState  # [S, ...]


def epsilon_at(config: Config, step: jax.Array) -> jax.Array:
    """Linear ε schedule from eps_start to eps_end over the first exploration_steps steps."""
    frac = jnp.minimum(1.0, step / config.exploration_steps)
    return config.eps_start + frac * (config.eps_end - config.eps_start)


def learns_at(config: Config, step: jax.Array) -> jax.Array:
    """Whether 0-based environment step `step` is followed by a gradient step."""
    return (step + 1 >= config.learning_starts) & ((step + 1) % config.train_every == 0)


def copies_targets_at(config: Config, step: jax.Array) -> jax.Array:
    """Whether the target networks are copied from the online ones after step `step`."""
    return (step + 1) % config.target_update_every == 0


class PeriodOutput(NamedTuple):
    """What one evaluation period returns; every leaf has a leading seed axis."""

    steps: StepRecord  # [S, eval_every]
    metrics: UpdateMetrics  # [S, eval_every, ...]
    eval_returns: jax.Array  # [S, eval_episodes]
    eval_lengths: jax.Array  # [S, eval_episodes]


class Trainer(NamedTuple):
    """A run as two pure functions: `init(keys[S])` and `period(runners, keys, p)`.

    `period` advances every seed by `eval_every` environment steps, then evaluates; a whole run
    is `init` followed by `period` for p = 0 … num_evals − 1. The CLI calls the compiled
    `period` from Python once per period (progress bar, checkpoints); `make_train` scans it.
    """

    init: Callable[[jax.Array], RunnerState]
    period: Callable[[RunnerState, jax.Array, jax.Array], tuple[RunnerState, PeriodOutput]]


def make_trainer(config: Config) -> Trainer:
    """Build the run's pure functions for the config (jit them; they hold no Python per step)."""
    env, env_params = env_for(config)
    num_actions = env.num_actions(env_params)
    obs_shape = env.observation_shape(env_params)
    max_episode_steps = int(env_params.max_steps)
    agent_fns = make_agent(config, num_actions)

    def init_runner(key) -> RunnerState:
        net_key, env_key, run_key = jax.random.split(key, 3)
        obs, env_state = env.reset(env_key, env_params)
        agent = agent_fns.init(net_key, obs)
        zeros = EpisodeStats(jnp.float32(0), jnp.int32(0), jnp.int32(0), jnp.int32(0))
        return RunnerState(agent, replay.init_buffer(config.buffer_size, obs_shape),
                           env_state, obs, zeros, run_key)

    def env_step(runner: RunnerState, epsilon) -> tuple[RunnerState, StepRecord]:
        key, act_key, step_key, reset_key = jax.random.split(runner.key, 4)
        action, took_short, differed = agent_fns.act(act_key, runner.agent.params, runner.obs,
                                                     epsilon)
        next_obs, env_state, reward, terminated, truncated = env.step(
            step_key, runner.env_state, action, env_params)
        buffer = replay.add(runner.buffer, replay.Transition(
            runner.obs, action, reward, next_obs,
            terminated | (truncated & config.truncation_is_termination)))
        ep = runner.episode
        ep = EpisodeStats(ep.ret + reward, ep.length + 1, ep.short_steps + took_short,
                          ep.differ_steps + differed)
        done = terminated | truncated
        record = StepRecord(done, terminated, ep.ret, ep.length,
                            ep.short_steps / ep.length, ep.differ_steps / ep.length,
                            took_short, differed)
        reset_obs, reset_state = env.reset(reset_key, env_params)
        env_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, env_state)
        obs = jnp.where(done, reset_obs, next_obs)
        ep = jax.tree.map(lambda x: jnp.where(done, jnp.zeros_like(x), x), ep)
        return runner.replace(buffer=buffer, env_state=env_state, obs=obs, episode=ep,
                              key=key), record

    def learn(runner: RunnerState) -> tuple[RunnerState, UpdateMetrics]:
        key, sample_key = jax.random.split(runner.key)
        batch = replay.sample(runner.buffer, sample_key, config.batch_size)
        agent, metrics = agent_fns.learn(runner.agent, batch)
        return runner.replace(agent=agent, key=key), metrics

    def skip_learn(runner: RunnerState) -> tuple[RunnerState, UpdateMetrics]:
        agent, metrics = agent_fns.skip_learn(runner.agent)
        return runner.replace(agent=agent), metrics

    def copy_targets(runner: RunnerState) -> RunnerState:
        return runner.replace(agent=agent_fns.copy_targets(runner.agent))

    def train_step(runners: RunnerState, step) -> tuple[RunnerState, tuple]:
        """One environment step (and maybe a gradient step) for every seed; `step` is 0-based."""
        runners, record = jax.vmap(env_step, in_axes=(0, None))(runners, epsilon_at(config, step))
        learning = learns_at(config, step)
        runners, metrics = jax.lax.cond(learning, jax.vmap(learn), jax.vmap(skip_learn), runners)
        runners = jax.lax.cond(copies_targets_at(config, step),
                               jax.vmap(copy_targets), lambda r: r, runners)
        return runners, (record, metrics)

    def eval_episode(params, key) -> tuple[jax.Array, jax.Array]:
        """One greedy episode (ε = 0; NPV keeps its selector): its return and length."""
        reset_key, key = jax.random.split(key)
        obs, state = env.reset(reset_key, env_params)

        def running(carry):
            return ~carry[-1] & (carry[4] < max_episode_steps)

        def body(carry):
            obs, state, key, ret, length, done = carry
            key, act_key, step_key = jax.random.split(key, 3)
            action, _, _ = agent_fns.act(act_key, params, obs, 0.0)
            obs, state, reward, terminated, truncated = env.step(step_key, state, action,
                                                                 env_params)
            return obs, state, key, ret + reward, length + 1, terminated | truncated

        carry = (obs, state, key, jnp.float32(0), jnp.int32(0), jnp.bool_(False))
        carry = jax.lax.while_loop(running, body, carry)
        return carry[3], carry[4]

    def evaluate(runner: RunnerState, seed_key, period) -> tuple[jax.Array, jax.Array]:
        # Evaluation draws from its own key stream, so its settings never change training.
        keys = jax.random.split(jax.random.fold_in(seed_key, period), config.eval_episodes)
        return jax.vmap(eval_episode, in_axes=(None, 0))(runner.agent.params, keys)

    def init(keys: jax.Array) -> RunnerState:
        return jax.vmap(init_runner)(keys)

    def period(runners: RunnerState, keys: jax.Array, period_index) -> tuple[
            RunnerState, PeriodOutput]:
        steps = period_index * config.eval_every + jnp.arange(config.eval_every)
        runners, (records, metrics) = jax.lax.scan(train_step, runners, steps)
        eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1 << 30))(keys)
        returns, lengths = jax.vmap(evaluate, in_axes=(0, 0, None))(
            runners, eval_keys, period_index)
        seed_major = partial(jnp.moveaxis, source=0, destination=1)  # [E, S, ...] -> [S, E, ...]
        return runners, PeriodOutput(jax.tree.map(seed_major, records),
                                     jax.tree.map(seed_major, metrics), returns, lengths)

    return Trainer(init, period)


def make_train(config: Config) -> Callable[[jax.Array], TrainOutput]:
    """`train(keys[S]) -> TrainOutput`: the whole run as one function; jit it to compile it."""
    trainer = make_trainer(config)

    def train(keys: jax.Array) -> TrainOutput:
        def one_period(runners, period_index):
            return trainer.period(runners, keys, period_index)

        runners, outputs = jax.lax.scan(one_period, trainer.init(keys),
                                        jnp.arange(config.num_evals))
        return join_periods(outputs, runners)

    return train


def join_periods(outputs: PeriodOutput, final: RunnerState) -> TrainOutput:
    """Join per-period outputs stacked on a leading period axis ([P, S, …]) into one run.

    Works on jax and numpy arrays alike (the CLI joins numpy copies of each period).
    """
    def steps_major(x):  # [P, S, E, ...] -> [S, P*E, ...]
        x = x.swapaxes(0, 1)
        return x.reshape(x.shape[0], -1, *x.shape[3:])

    return TrainOutput(
        steps=jax.tree.map(steps_major, outputs.steps),
        metrics=jax.tree.map(steps_major, outputs.metrics),
        eval_returns=outputs.eval_returns.swapaxes(0, 1),  # [P, S, E] -> [S, P, E]
        eval_lengths=outputs.eval_lengths.swapaxes(0, 1),
        final=final,
    )


def seed_keys(config: Config) -> jax.Array:
    """One key per seed, from the seed number alone (seed i is the same run in any batch)."""
    return jnp.stack([jax.random.key(s) for s in config.seed_list])


def env_for(config: Config) -> tuple[Any, Any]:
    """The config's environment and its parameters (the gridworld's from the grid_* fields).

    `gymnax:ID` and names registered with `npvdqn.envs.register_jax_env` go through
    `npvdqn.envs.gymnax_adapter`; `gymnasium:ID` environments are not JAX ones (see host.py).
    """
    if config.env not in ENVS:
        return make_jax_env(config.env)
    env, env_params = make_env(config.env)
    if config.env == "gridworld":
        env_params = env_params.replace(half_width=config.grid_half_width,
                                        num_goals=config.grid_goals,
                                        max_steps=config.grid_max_steps)
    return env, env_params
