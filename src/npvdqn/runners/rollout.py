"""The rollout runner: learners that learn from rollouts of many environments per seed, with no
replay (PPO today: `core.actor_critic`), behind the compiled runner's `Trainer(init, period)`.

Each seed steps `member.num_envs` environments together; every environment step of all of them
(a *vector step*) is written into the seed's rollout of `member.num_steps` vector steps, and
after each `num_steps`-th vector step, for all seeds at once, the member learns from it
(`member.learn`: PPO's epochs of minibatches). "The rollout is full" is a branch on the global
vector step (`lax.cond` on a scalar outside the seeds' `vmap`), as DQN's "learning has
started" is in `step.py`, so an evaluation period of `eval_every` transitions need not hold a
whole number of rollouts: a rollout goes on across periods (its part so far is in the state,
so checkpoints and exact resume need nothing more), and a last one cut short by the run's end
is not learnt from (PureJaxRL's `NUM_UPDATES = TOTAL_TIMESTEPS // NUM_STEPS // NUM_ENVS`).

What comes out is what the replay runner's periods give (`base.PeriodOutput`), so the run
folder, progress bar, TensorBoard, checkpoints and the worker split read both alike: the
records of one period's transitions in vector-step-major order (transition `t·N + n` is
environment n at vector step t, so `step` in episodes.csv counts a seed's transitions, as
PureJaxRL's `timestep · NUM_ENVS` does), and an update's metrics at the last transition of
the vector step that made it (`updated` False elsewhere).

A member that learns from rollouts differently is another `RolloutMember`: PQN's
(`core.pqn_member`: λ-returns of a Q-network, ε-greedy over the vector step) is one;
`core.rollout_members` picks the config's. This runner, its keys, records and checkpoints stay.

Keys: a seed's key is split into (next key, act key, env step key, env reset key) each vector
step, each of the last three into one per environment, and into (next key, learn key) by an
update.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from npvdqn.config import Config
from npvdqn.core.actor_critic import Rollout, RolloutMember
from npvdqn.core.rollout_members import rollout_member
from npvdqn.runners.base import PeriodOutput, Trainer, evaluate_greedy
from npvdqn.runners.environment import env_for
from npvdqn.runners.greedy import play_greedy
from npvdqn.runners.step import Action, EpisodeStats, StepRecord, add_to_episode, zero_episode


@flax.struct.dataclass
class RolloutLearner:
    """A seed's learner (the field names of `step.Learner`, which saved agents and the memory
    estimate read): the member's state, the rollout being filled, the key."""

    agent: Any  # params (`.params`, what a saved agent plays) and optimiser state
    buffer: Rollout  # [T, N, ...]
    key: jax.Array


@flax.struct.dataclass
class RolloutState:
    """Everything one seed carries from vector step to vector step (batched: a seed axis)."""

    learner: RolloutLearner
    episode: EpisodeStats  # [N]
    env_state: Any  # [N, ...]
    obs: jax.Array  # [N, D]


def _where_done(done: jax.Array, new, old):
    """`new` where an environment's episode ended, else `old` (leaves [N, ...], done [N])."""
    def pick(n, o):
        return jnp.where(done.reshape(done.shape + (1,) * (n.ndim - 1)), n, o)

    return jax.tree.map(pick, new, old)


def _empty_rollout(num_steps: int, num_envs: int, obs_shape) -> Rollout:
    obs = jnp.zeros((num_steps, num_envs, *obs_shape), jnp.float32)
    flags = jnp.zeros((num_steps, num_envs), bool)
    return Rollout(obs, jnp.zeros((num_steps, num_envs), jnp.int32),
                   jnp.zeros((num_steps, num_envs), jnp.float32), flags, flags, obs)


def _at_last_transition(num_envs: int, x: jax.Array) -> jax.Array:
    """A vector step's value [V, S, ...] spread over its transitions [S, V·N, ...]: at the last
    one, zero (False) at the others."""
    v, s = x.shape[:2]
    zeros = jnp.zeros((v, s, num_envs - 1, *x.shape[2:]), x.dtype)
    spread = jnp.concatenate([zeros, x[:, :, None]], axis=2)  # [V, S, N, ...]
    return jnp.moveaxis(spread, 0, 1).reshape(s, v * num_envs, *x.shape[2:])


def _transition_major(x: jax.Array) -> jax.Array:
    """Records [V, S, N, ...] -> [S, V·N, ...], transition t·N + n."""
    v, s, n = x.shape[:3]
    return jnp.moveaxis(x, 0, 1).reshape(s, v * n, *x.shape[3:])


def make_rollout_trainer(config: Config, member: RolloutMember | None = None) -> Trainer:
    """The run's pure functions (`base.Trainer`) for a rollout member (default: the config's,
    `rollout_members.rollout_member`); `eval_every` must be a multiple of its `num_envs`."""
    env, env_params = env_for(config)
    obs_shape = tuple(env.observation_shape(env_params))
    member = member or rollout_member(config, env.num_actions(env_params))
    num_envs, num_steps = member.num_envs, member.num_steps
    vector_steps = config.eval_every // num_envs
    reset_all = jax.vmap(env.reset, in_axes=(0, None))
    step_all = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def init_runner(key) -> RolloutState:
        net_key, env_key, run_key = jax.random.split(key, 3)
        agent = member.init(net_key, jnp.zeros(obs_shape, jnp.float32))
        obs, env_state = reset_all(jax.random.split(env_key, num_envs), env_params)
        episodes = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs,)), zero_episode())
        learner = RolloutLearner(agent, _empty_rollout(num_steps, num_envs, obs_shape), run_key)
        return RolloutState(learner, episodes, env_state, obs)

    def env_step(runner: RolloutState, step) -> tuple[RolloutState, StepRecord]:
        """One seed's vector step `step` (global): act, step, write its rollout slot, reset
        where done."""
        learner = runner.learner
        key, act_key, step_key, reset_key = jax.random.split(learner.key, 4)
        action = Action(*jax.vmap(member.sample, in_axes=(0, None, 0, None))(
            jax.random.split(act_key, num_envs), learner.agent.params, runner.obs, step))
        with jax.named_scope("environment"):
            next_obs, env_state, reward, terminated, truncated = step_all(
                jax.random.split(step_key, num_envs), runner.env_state, action.action,
                env_params)
        episode, record = jax.vmap(add_to_episode)(runner.episode, action, reward, terminated,
                                                   truncated)
        if config.truncation_is_termination:  # the learner sees a time limit as an end
            terminated = terminated | truncated
        written = Rollout(runner.obs, action.action, reward, terminated, truncated, next_obs)
        buffer = jax.tree.map(lambda buf, x: buf.at[step % num_steps].set(x), learner.buffer,
                              written)
        with jax.named_scope("environment"):
            reset_obs, reset_state = reset_all(jax.random.split(reset_key, num_envs),
                                               env_params)
            env_state = _where_done(record.done, reset_state, env_state)
            obs = _where_done(record.done, reset_obs, next_obs)
        learner = learner.replace(buffer=buffer, key=key)
        return RolloutState(learner, episode, env_state, obs), record

    def learn(learner: RolloutLearner):
        key, learn_key = jax.random.split(learner.key)
        agent, metrics = member.learn(learner.agent, learner.buffer, learn_key)
        return learner.replace(agent=agent, key=key), metrics

    def skip_learn(learner: RolloutLearner):
        agent, metrics = member.skip_learn(learner.agent)
        return learner.replace(agent=agent), metrics

    def one_step(runners: RolloutState, step) -> tuple[RolloutState, tuple]:
        """Vector step `step` (0-based, global) of every seed, then maybe an update."""
        runners, records = jax.vmap(env_step, in_axes=(0, None))(runners, step)
        learners, metrics = jax.lax.cond((step + 1) % num_steps == 0, jax.vmap(learn),
                                         jax.vmap(skip_learn), runners.learner)
        return runners.replace(learner=learners), (records, metrics)

    def init(keys: jax.Array) -> RolloutState:
        return jax.vmap(init_runner)(keys)

    def period(runners: RolloutState, keys: jax.Array, period_index) -> tuple[
            RolloutState, PeriodOutput]:
        steps = period_index * vector_steps + jnp.arange(vector_steps)
        runners, (records, metrics) = jax.lax.scan(one_step, runners, steps)
        returns, lengths = evaluate_greedy(config, partial(play_greedy, env, env_params,
                                                           member.act),
                                           runners.learner.agent.params, keys, period_index)
        return runners, PeriodOutput(jax.tree.map(_transition_major, records),
                                     jax.tree.map(partial(_at_last_transition, num_envs),
                                                  metrics), returns, lengths)

    return Trainer(init, period)
