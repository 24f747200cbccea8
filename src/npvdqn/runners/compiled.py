"""The compiled runner: `make_train(config) -> train(keys)` runs all seeds of a run at once.

One `jax.jit` program holds everything: environment steps, the training step of
`npvdqn.runners.step` (acting with the NPV selector, replay, gradient steps on every horizon
from the same minibatch, target copies) and the greedy evaluations. The run is an outer
`lax.scan` over evaluation periods, each an inner `lax.scan` over `eval_every` environment
steps followed by one evaluation. Seeds are a `vmap` inside the step; the global step counter
stays a scalar outside it.

DQN is the same program with one horizon (H = 1); NPV-DQN has two (H = 2, long first).
PPO and PQN (`config.on_rollouts`) have a program of their own shape, `runners.rollout`'s,
behind the same `Trainer`: `make_trainer` picks it once, and everything here and in
`parallel.py` runs either.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.config import Config
from npvdqn.core.agent import make_agent
from npvdqn.core.schedules import epsilon_at
from npvdqn.runners.base import (
    PeriodObserver,
    PeriodOutput,
    Spaces,
    Trainer,
    TrainOutput,
    evaluate_greedy,
    join_periods,
    loop_periods,
    seed_keys,
    stack_periods,
)
from npvdqn.runners.environment import env_for
from npvdqn.runners.greedy import GreedyCarry, greedy_act, play_greedy
from npvdqn.runners.rollout import make_rollout_trainer
from npvdqn.runners.step import EpisodeStats, Learner, StepRecord, make_step, zero_episode
from npvdqn.runners.threefry import unrolled_threefry

COMPILER_OPTIONS = {"xla_cpu_copy_insertion_use_region_analysis": True}
"""XLA options of the period program: with region analysis, copy insertion leaves out the
copies of the carry around the step's conditional (the same bits)."""


@flax.struct.dataclass
class RunnerState:
    """Everything one seed carries from step to step (batched: a leading seed axis)."""

    learner: Learner
    episode: EpisodeStats
    env_state: Any
    obs: jax.Array  # [D]


def make_trainer(config: Config) -> Trainer:
    """Build the run's pure functions for the config (jit them; they hold no Python per step):
    the replay step's here, a rollout learner's (`config.on_rollouts`: PPO, PQN) the rollout
    runner's."""
    if config.on_rollouts:
        return make_rollout_trainer(config)
    env, env_params = env_for(config)
    obs_shape = env.observation_shape(env_params)
    agent = make_agent(config, env.num_actions(env_params))
    train_step = make_step(config, agent, obs_shape)

    def init_runner(key) -> RunnerState:
        learner, env_key = train_step.init(key)
        obs, env_state = env.reset(env_key, env_params)
        return RunnerState(learner, zero_episode(), env_state, obs)

    def env_step(runner: RunnerState, epsilon) -> tuple[RunnerState, StepRecord]:
        """One seed's environment step: act, step, observe, reset where the episode ended."""
        learner, action, env_keys = train_step.act(runner.learner, runner.obs, epsilon)
        with jax.named_scope("environment"):
            next_obs, env_state, reward, terminated, truncated = env.step(
                env_keys.step, runner.env_state, action.action, env_params)
        learner, episode, record = train_step.observe(learner, runner.episode, runner.obs,
                                                      action, reward, next_obs, terminated,
                                                      truncated)
        with jax.named_scope("environment"):
            reset_obs, reset_state = env.reset(env_keys.reset, env_params)
            env_state = jax.tree.map(lambda r, s: jnp.where(record.done, r, s), reset_state,
                                     env_state)
            obs = jnp.where(record.done, reset_obs, next_obs)
        return RunnerState(learner, episode, env_state, obs), record

    def one_step(runners: RunnerState, step) -> tuple[RunnerState, tuple]:
        """One environment step (and maybe a gradient step) for every seed; `step` is 0-based."""
        runners, record = jax.vmap(env_step, in_axes=(0, None))(runners, epsilon_at(config, step))
        learners, metrics = train_step.update(runners.learner, step)
        return runners.replace(learner=learners), (record, metrics)

    def evaluate(runners: RunnerState, keys, period) -> tuple[jax.Array, jax.Array]:
        return evaluate_greedy(config, partial(play_greedy, env, env_params, agent.act),
                               runners.learner.agent.params, keys, period)

    def init(keys: jax.Array) -> RunnerState:
        return jax.vmap(init_runner)(keys)

    def period(runners: RunnerState, keys: jax.Array, period_index) -> tuple[
            RunnerState, PeriodOutput]:
        steps = period_index * config.eval_every + jnp.arange(config.eval_every)
        runners, (records, metrics) = jax.lax.scan(one_step, runners, steps)
        returns, lengths = evaluate(runners, keys, period_index)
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


INIT_COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}
"""XLA options of the seeds' starting-state program, which runs once: LLVM's first level of
optimisation compiles it faster than XLA's default (DQN's CartPole init 2.5 -> 2.0 s on a quiet
machine, 6.6 -> 2.8 s under load; the others about level), with the same bytes (checked on
every kind of committed config: docs/speed.md, "Start-up")."""


def init_runners(trainer: Trainer, keys: jax.Array) -> RunnerState:
    """Every seed's starting state, from a program compiled with straight-line Threefry
    hashes (`threefry.py`: the same numbers; it compiles in about half the time) and
    `INIT_COMPILER_OPTIONS`."""
    with unrolled_threefry():
        lowered = jax.jit(trainer.init).lower(keys)
    return lowered.compile(compiler_options=INIT_COMPILER_OPTIONS)(keys)


def compile_period(trainer: Trainer, runners: RunnerState, keys: jax.Array):
    """The period program compiled for these shapes (its first argument donated), its Threefry
    hashes straight-line code (`threefry.py`: the same numbers, fewer thunks)."""
    with unrolled_threefry():
        lowered = jax.jit(trainer.period, donate_argnums=0).lower(runners, keys, jnp.int32(0))
    return lowered.compile(compiler_options=COMPILER_OPTIONS)


class CompiledRunner:
    """JAX environments: the period program compiled once and run once per evaluation period
    in this process; the joined run is bit for bit `jax.jit(make_train(config))(keys)`. Its
    trainer is built once, for the memory check, a resume's templates and the run alike."""

    def __init__(self, config: Config):
        self.config = config
        env, env_params = env_for(config)  # ConfigError before any training
        obs_shape = tuple(env.observation_shape(env_params))
        self.spaces = Spaces(env.num_actions(env_params), obs_shape, 0, obs_shape)
        self._env = (env, env_params)

    @functools.cached_property
    def trainer(self) -> Trainer:
        """The run's pure functions (`make_trainer`), built on first use."""
        return make_trainer(self.config)

    def run(self, *, observers: Sequence[PeriodObserver] = (),
            start_from: Any = None) -> tuple[TrainOutput, dict]:
        config = self.config
        keys = seed_keys(config)
        trainer = self.trainer
        start = time.perf_counter()
        runners = init_runners(trainer, keys) if start_from is None else start_from.runners
        period = compile_period(trainer, runners, keys)
        compile_seconds = time.perf_counter() - start
        start = time.perf_counter()
        outputs = [] if start_from is None else list(start_from.outputs)

        def on_period(done: int, output: PeriodOutput, runners: RunnerState) -> None:
            outputs.append(output)
            for observe in observers:
                observe(done, output, runners)

        runners = loop_periods(period, runners, keys, first=len(outputs),
                               last=config.num_evals, on_period=on_period)
        runners = jax.block_until_ready(runners)
        run_seconds = time.perf_counter() - start
        return stack_periods(outputs, runners), {"compile_seconds": compile_seconds,
                                                 "run_seconds": run_seconds}

    def templates(self) -> tuple[RunnerState, PeriodOutput]:
        keys = seed_keys(self.config)
        runners = jax.eval_shape(self.trainer.init, keys)
        return runners, jax.eval_shape(self.trainer.period, runners, keys, jnp.int32(0))[1]

    def saved_state(self, runners: RunnerState) -> tuple[RunnerState, bytes]:
        return runners, b""

    def _play(self, *, record: bool):
        env, env_params = self._env
        act = greedy_act(self.config, self.spaces.num_actions)
        return partial(play_greedy, env, env_params, act, record=record)

    def greedy_episodes(self, params, *, episodes: int, seed: int
                        ) -> tuple[np.ndarray, np.ndarray]:
        keys = jax.random.split(jax.random.key(seed), episodes)
        ends = jax.jit(jax.vmap(self._play(record=False), in_axes=(None, 0)))(params, keys)
        return np.asarray(ends.episode_return), np.asarray(ends.length)

    def greedy_rollout(self, params, *, seed: int) -> GreedyCarry:
        """One recorded greedy episode (for render), its keys drawn from `seed`."""
        return jax.device_get(jax.jit(self._play(record=True))(params, jax.random.key(seed)))
