"""One step of training, written once for every runner.

A step of one seed is: draw the step's keys and act (`act`), let the environment move (the
runner's part: a compiled JAX env, or Gymnasium on the host), then store the transition and
update the episode totals (`observe`), then, for all seeds at once, maybe one gradient step and
maybe a target copy (`update`). The runners differ only in who steps the environment, so a
compiled run and a host run of the same deterministic environment are the same run: the keys
are drawn in the same order, from the same stream, in both.

Each part runs under a `jax.named_scope` of `PARTS` (metadata only: the compiled program is the
same without them), so that a profile's or the compiled program's op names say which part an op
belongs to (benchmarks/profile_step.py).

Keys: a seed's `Learner.key` is split into (next key, act key, env step key, env reset key) by
`act`, then into (next key, sample key) by a gradient step; with noisy layers, into (next key,
sample key, noise key), and the act key also draws the acting noise (`agent.make_agent`), so
no other config's key stream changes. A host runner draws the env keys too and leaves them
unused, so its key stream stays that of the compiled runner.

`act` and `observe` are per seed and per transition (vmap them over seeds); `update` takes
the batch of all seeds, so that "learning has started" is a real branch (`lax.cond` on the
global step, a scalar outside the vmap), not a select. "Copy the targets now" is a select on
that scalar: as a branch, its other side (taken on all but one step in `target_update_every`)
copied every target parameter into the conditional's result, and a select is written in
place. Either way the numbers are the same.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from npvdqn.config import Config
from npvdqn.core import replay
from npvdqn.core.agent import Agent, AgentState, UpdateMetrics
from npvdqn.core.schedules import copies_targets_at, learns_at

PARTS = ("keys", "acting", "environment", "replay_add", "records", "replay_sample", "learning",
         "target_copy")
"""The named scopes of a step's parts (`environment` is the runner's; see the module docstring)."""


@flax.struct.dataclass
class EpisodeStats:
    """Running totals of the episode in progress (one environment)."""

    ret: jax.Array  # float32
    length: jax.Array  # int32
    short_steps: jax.Array  # int32: steps that took Q''s action
    differ_steps: jax.Array  # int32: of those, steps where it differed from argmax Q


@flax.struct.dataclass
class Learner:
    """What one seed carries from step to step besides its environment(s)."""

    agent: AgentState
    buffer: replay.ReplayBuffer
    key: jax.Array


class Action(NamedTuple):
    """The agent's choice in one state."""

    action: jax.Array  # int32
    head: jax.Array  # int32: whose argmax acted (0: Q or exploration; -1: hyperbolic sum)
    differed: jax.Array  # bool: a greedy action other than argmax Q

    @property
    def took_short(self) -> jax.Array:
        """A short-horizon head acted (the selector took its action)."""
        return self.head > 0


class EnvKeys(NamedTuple):
    """The keys a JAX environment steps and resets with (a host env ignores them)."""

    step: jax.Array
    reset: jax.Array


class StepRecord(NamedTuple):
    """Per environment step; the episode fields are meaningful where `done`."""

    done: jax.Array  # bool: an episode ended at this step
    terminated: jax.Array  # bool: ...by a true termination (else truncation)
    episode_return: jax.Array  # float32
    episode_length: jax.Array  # int32
    episode_short_frac: jax.Array  # float32
    episode_differ_frac: jax.Array  # float32
    took_short: jax.Array  # bool: this step took a short head's action
    differed: jax.Array  # bool: ...and it differed from argmax Q
    acting_head: jax.Array  # int32: the head that acted (Action.head)


class TrainStep(NamedTuple):
    """The step's pure functions (see the module docstring)."""

    init: Callable[[jax.Array], tuple[Learner, jax.Array]]  # seed key -> (learner, env key)
    act: Callable[[Learner, jax.Array, jax.Array], tuple[Learner, Action, EnvKeys]]
    observe: Callable[..., tuple[Learner, EpisodeStats, StepRecord]]
    update: Callable[[Learner, jax.Array], tuple[Learner, UpdateMetrics]]


def zero_episode() -> EpisodeStats:
    return EpisodeStats(jnp.float32(0), jnp.int32(0), jnp.int32(0), jnp.int32(0))


def add_to_episode(episode: EpisodeStats, action: Action, reward, terminated, truncated
                   ) -> tuple[EpisodeStats, StepRecord]:
    """The episode's totals with one more step, restarted at zero where the episode ended
    (`terminated | truncated`), and the step's record (the episode's totals up to here)."""
    ep = EpisodeStats(episode.ret + reward, episode.length + 1,
                      episode.short_steps + action.took_short,
                      episode.differ_steps + action.differed)
    done = terminated | truncated
    record = StepRecord(done, terminated, ep.ret, ep.length, ep.short_steps / ep.length,
                        ep.differ_steps / ep.length, action.took_short, action.differed,
                        action.head)
    return jax.tree.map(lambda x: jnp.where(done, jnp.zeros_like(x), x), ep), record


def init_learner(config: Config, agent: Agent, obs_shape: tuple[int, ...],
                 key) -> tuple[Learner, jax.Array]:
    """A seed's learner from its seed key, and the key its environment resets with (the
    networks' initial values depend on the observation's shape only): `TrainStep.init`."""
    net_key, env_key, run_key = jax.random.split(key, 3)
    learner = Learner(agent.init(net_key, jnp.zeros(obs_shape, jnp.float32)),
                      replay.init_buffer(config.buffer_size, obs_shape, prioritized=config.per),
                      run_key)
    return learner, env_key


def make_step(config: Config, agent: Agent, obs_shape: tuple[int, ...]) -> TrainStep:
    """The training step of `config` for the agent `make_agent(config, …)` gave."""
    sampler = replay.make_sampler(config)
    learn_keys = 3 if config.noisy else 2  # noisy layers: a third key, the update's noise

    def act(learner: Learner, obs, epsilon) -> tuple[Learner, Action, EnvKeys]:
        with jax.named_scope("keys"):
            key, act_key, step_key, reset_key = jax.random.split(learner.key, 4)
        with jax.named_scope("acting"):
            action = Action(*agent.act(act_key, learner.agent.params, obs, epsilon))
        return learner.replace(key=key), action, EnvKeys(step_key, reset_key)

    def observe(learner: Learner, episode: EpisodeStats, obs, action: Action, reward,
                next_obs, terminated, truncated) -> tuple[Learner, EpisodeStats, StepRecord]:
        """Store the transition (`next_obs` the true next observation, also at a time limit)
        and add it to the episode; the episode totals restart where it ended. The stored
        `terminated` cuts the bootstrap: the env's own, or with `truncation_is_termination` the
        paper-literal end of either kind (the record keeps the env's own flag)."""
        with jax.named_scope("replay_add"):
            cuts_bootstrap = terminated | (truncated & config.truncation_is_termination)
            buffer = replay.add(learner.buffer, replay.Transition(
                obs, action.action, reward, next_obs, cuts_bootstrap, truncated))
        with jax.named_scope("records"):
            episode, record = add_to_episode(episode, action, reward, terminated, truncated)
        return learner.replace(buffer=buffer), episode, record

    def learn(learner: Learner, step) -> tuple[Learner, UpdateMetrics]:
        with jax.named_scope("keys"):
            key, sample_key, *noise_key = jax.random.split(learner.key, learn_keys)
        with jax.named_scope("replay_sample"):
            drawn = sampler.sample(learner.buffer, sample_key, step)
        with jax.named_scope("learning"):
            state, metrics, td_abs = agent.learn(learner.agent, drawn.batch, drawn.weights,
                                                 step, *noise_key)
        with jax.named_scope("replay_sample"):
            buffer = sampler.reprioritize(learner.buffer, drawn, td_abs)
        return learner.replace(agent=state, buffer=buffer, key=key), metrics

    def skip_learn(learner: Learner, step) -> tuple[Learner, UpdateMetrics]:
        with jax.named_scope("learning"):
            state, metrics = agent.skip_learn(learner.agent)
        return learner.replace(agent=state), metrics

    def copy_targets(learner: Learner) -> Learner:
        return learner.replace(agent=agent.copy_targets(learner.agent))

    def update(learners: Learner, step) -> tuple[Learner, UpdateMetrics]:
        """After 0-based step `step`, for every seed [S]: maybe learn, maybe copy targets."""
        learners, metrics = jax.lax.cond(learns_at(config, step),
                                         jax.vmap(learn, in_axes=(0, None)),
                                         jax.vmap(skip_learn, in_axes=(0, None)), learners, step)
        with jax.named_scope("target_copy"):
            copy_now = copies_targets_at(config, step)
            copied = jax.vmap(copy_targets)(learners)
            learners = jax.tree.map(lambda new, old: jnp.where(copy_now, new, old), copied,
                                    learners)
        return learners, metrics

    return TrainStep(functools.partial(init_learner, config, agent, obs_shape), act, observe,
                     update)

