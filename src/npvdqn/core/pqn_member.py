"""PQN as a learner of the rollout runner, with a Q-head per discount (NPV-PQN).

`make_pqn_member(config, num_actions)` returns a `actor_critic.RolloutMember` that keeps
purejaxql's `pqn_gymnax.py` design (docs/family.md): no replay buffer and no target network;
each seed steps `pqn_num_envs` environments, acts ε-greedily (ε falls linearly over the first
`pqn_eps_decay` of the run's updates), and after every `pqn_num_steps` steps learns from the
rollout: the λ-return of each transition (`pqn.lambda_returns`, bootstrapped with the max over
Q at the next steps, of the parameters that acted), then `pqn_epochs` passes of
`pqn_minibatches` shuffled minibatches of the squared TD loss; RAdam after the gradient's global
norm is clipped, its rate falling linearly over the run's gradient steps.

The Q-network is purejaxql's: hidden layers of Dense, LayerNorm, ReLU, then a linear output
(flax's default initialisation). With H discounts (`npv-pqn`) there are H heads, long first:
`separate` gives each head its own network (and its own gradient clip and optimiser moments, so
each head learns as a lone PQN would), `shared` one trunk with a head each. Each head's
λ-return uses its own discount; acting reads the heads' Q-values through NPV-DQN's selector
(`selection.make_head_selector`), so every acting rule means what it means for NPV-DQN.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, NamedTuple

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax

from npvdqn.config import Config
from npvdqn.core import pqn, selection
from npvdqn.core.actor_critic import Rollout, RolloutMember


class PQNMetrics(NamedTuple):
    """Of one update (one rollout's epochs of minibatches); meaningful where `updated`. The
    fields are DQN's head metrics (`agent.HEAD_METRICS`), so the train log and the divergence
    watch read them alike."""

    updated: jax.Array  # bool
    loss: jax.Array  # [H] each head's squared TD loss, mean over the update's minibatches
    target_var: jax.Array  # [H] variance over the rollout of each head's λ-return
    q_mean: jax.Array  # [H] each head's mean Q(s, a) of the taken actions over the rollout


PQN_SHARED_METRICS = ()
"""The `PQNMetrics` with one number per update (besides the head metrics and `updated`)."""


@flax.struct.dataclass
class PQNState:
    params: Any
    opt_state: Any


class LayerNormMLP(nn.Module):
    """purejaxql's `QNetwork` with `norm_type=layer_norm`: Dense, LayerNorm, ReLU per hidden
    layer, then a linear output (flax's default initialisation throughout)."""

    hidden: Sequence[int]
    num_outputs: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.LayerNorm()(nn.Dense(width)(x)))
        return nn.Dense(self.num_outputs)(x)


class PQNNetwork(NamedTuple):
    init: Callable[[jax.Array, jax.Array], Any]
    apply: Callable[[Any, jax.Array], jax.Array]  # (params, obs [..., D]) -> Q [H, ..., A]


def make_pqn_network(num_actions: int, hidden: Sequence[int], *, num_heads: int,
                     layout: str) -> PQNNetwork:
    """The heads' Q-values, long first, in `layout` (`separate`: a network each, its
    parameters with a leading head axis; `shared`: one trunk, H·A outputs)."""
    if layout == "separate":
        mlp = LayerNormMLP(tuple(hidden), num_actions)
        return PQNNetwork(
            lambda key, obs: jax.vmap(mlp.init, in_axes=(0, None))(
                jax.random.split(key, num_heads), obs),
            lambda params, obs: jax.vmap(mlp.apply, in_axes=(0, None))(params, obs))
    mlp = LayerNormMLP(tuple(hidden), num_actions * num_heads)

    def apply(params, obs):
        out = mlp.apply(params, obs)  # [..., H * A]
        return jnp.moveaxis(out.reshape(*out.shape[:-1], num_heads, num_actions), -2, 0)

    return PQNNetwork(mlp.init, apply)


def make_optimizer(config: Config) -> optax.GradientTransformation:
    """purejaxql's: the global norm clipped to `pqn_max_grad_norm`, then RAdam at `pqn_lr`,
    falling linearly to 1e-20 over the run's gradient steps when `pqn_lr_decay`."""
    rate = config.pqn_lr
    if config.pqn_lr_decay:
        rate = optax.linear_schedule(
            config.pqn_lr, 1e-20, config.pqn_updates * config.pqn_minibatches * config.pqn_epochs)
    return optax.chain(optax.clip_by_global_norm(config.pqn_max_grad_norm),
                       optax.radam(learning_rate=rate))


def epsilon_at_vector_step(config: Config, vector_step):
    """ε of the behaviour policy at 0-based vector step `vector_step` (all of a seed's
    environments step together): purejaxql's schedule over the updates done before it, from
    `pqn_eps_start` to `pqn_eps_end` over `pqn_eps_decay` of the run's updates."""
    schedule = optax.linear_schedule(config.pqn_eps_start, config.pqn_eps_end,
                                     config.pqn_eps_decay * config.pqn_updates)
    return schedule(vector_step // config.pqn_num_steps)


class _Batch(NamedTuple):
    """A rollout flattened to B = T·N samples, what the minibatches are cut from."""

    obs: jax.Array  # [B, D]
    action: jax.Array  # [B]
    target: jax.Array  # [B, H] each head's λ-return


def rollout_targets(config: Config, network: PQNNetwork, params, rollout: Rollout
                    ) -> tuple[jax.Array, jax.Array]:
    """(every head's λ-return [H, T, N], its Q(s, a) of the taken actions [H, T, N]), from the
    parameters that acted (no update happens inside a rollout), rewards scaled by
    `pqn_reward_scale`."""
    q = network.apply(params, rollout.obs)  # [H, T, N, A]
    max_next_q = network.apply(params, rollout.next_obs).max(axis=-1)  # [H, T, N]
    reward = rollout.reward * config.pqn_reward_scale

    def head_returns(gamma, max_q):  # one head's λ-returns, each env's column
        along_time = partial(pqn.lambda_returns, gamma=gamma, lambda_=config.pqn_lambda)
        return jax.vmap(along_time, in_axes=1, out_axes=1)(
            reward, rollout.terminated, rollout.truncated, max_q)

    targets = jax.vmap(head_returns)(jnp.asarray(config.gammas, jnp.float32), max_next_q)
    q_taken = jnp.take_along_axis(q, rollout.action[None, ..., None], axis=-1)[..., 0]
    return targets, q_taken


def make_pqn_member(config: Config, num_actions: int) -> RolloutMember:
    """PQN (`pqn`, or `npv-pqn` with a Q-head per discount), its acting rule chosen once."""
    num_heads = config.num_horizons
    network = make_pqn_network(num_actions, config.pqn_hidden, num_heads=num_heads,
                               layout=config.layout)
    optimizer = make_optimizer(config)
    # `separate`: each head its own clip and moments (its parameters' leading axis).
    per_head = config.layout == "separate"
    opt_init = jax.vmap(optimizer.init) if per_head else optimizer.init
    opt_update = jax.vmap(optimizer.update) if per_head else optimizer.update
    select = selection.selector_for(config)

    def init(key, obs) -> PQNState:
        params = network.init(key, obs)
        return PQNState(params, opt_init(params))

    def sample(key, params, obs, vector_step):
        """The behaviour policy's (action, head that acted, differed) in one state [D]:
        ε-greedy over the selector, ε of the vector step."""
        return select(key, network.apply(params, obs),
                      epsilon_at_vector_step(config, vector_step))

    def act(key, params, obs, epsilon):
        """(action, head that acted, differed) in one state [D] at ε (0 in evaluations)."""
        return select(key, network.apply(params, obs), epsilon)

    def minibatch_loss(params, minibatch: _Batch):
        q = network.apply(params, minibatch.obs)  # [H, b, A]
        q_taken = jnp.take_along_axis(q, minibatch.action[None, :, None], axis=-1)[..., 0]
        losses = jax.vmap(pqn.squared_td_loss)(q_taken, minibatch.target.T)  # [H]
        return losses.sum(), losses

    def minibatch_step(state: PQNState, minibatch: _Batch):
        grads, losses = jax.grad(minibatch_loss, has_aux=True)(state.params, minibatch)
        updates, opt_state = opt_update(grads, state.opt_state, state.params)
        return PQNState(optax.apply_updates(state.params, updates), opt_state), losses

    def epoch(carry, epoch_key):
        state, batch = carry
        order = jax.random.permutation(epoch_key, batch.obs.shape[0])
        minibatches = jax.tree.map(
            lambda x: x[order].reshape(config.pqn_minibatches, -1, *x.shape[1:]), batch)
        state, losses = jax.lax.scan(minibatch_step, state, minibatches)
        return (state, batch), losses

    def learn(state: PQNState, rollout: Rollout, key) -> tuple[PQNState, PQNMetrics]:
        """One update: every head's λ-returns, then `pqn_epochs` passes of
        `pqn_minibatches`."""
        targets, q_taken = rollout_targets(config, network, state.params, rollout)
        batch = _Batch(rollout.obs.reshape(-1, rollout.obs.shape[-1]),
                       rollout.action.reshape(-1), targets.reshape(num_heads, -1).T)
        (state, _), losses = jax.lax.scan(epoch, (state, batch),
                                          jax.random.split(key, config.pqn_epochs))
        return state, PQNMetrics(jnp.bool_(True), losses.mean(axis=(0, 1)),
                                 targets.var(axis=(1, 2)), q_taken.mean(axis=(1, 2)))

    def skip_learn(state: PQNState) -> tuple[PQNState, PQNMetrics]:
        zeros = jnp.zeros((num_heads,), jnp.float32)
        return state, PQNMetrics(jnp.bool_(False), zeros, zeros, zeros)

    return RolloutMember(config.pqn_num_envs, config.pqn_num_steps, init, sample, act, learn,
                         skip_learn)
