"""The learner: Q-networks of every horizon, their targets, Adam, acting and one gradient step.

`make_agent(config, num_actions)` returns pure functions that know nothing of environments or
of the loop around them, so the compiled trainer (built-in JAX environments) and any other
runner (environments on the host) share one implementation of NPV-DQN's maths.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from npvdqn.config import Config
from npvdqn.core import losses, selection
from npvdqn.core.networks import QNetwork, make_q_network
from npvdqn.core.replay import Transition


@flax.struct.dataclass
class AgentState:
    params: Any  # online networks, all horizons
    target_params: Any  # target networks, all horizons
    opt_state: Any


class UpdateMetrics(NamedTuple):
    """Of one gradient step; meaningful where `updated`."""

    updated: jax.Array  # bool
    loss: jax.Array  # [H] TD loss of each horizon
    target_var: jax.Array  # [H] minibatch variance of each horizon's own TD target
    target_var_short_sameq: jax.Array  # Var[r + γ' max Q̂(s')] with the long target net
    q_mean: jax.Array  # [H] mean predicted Q of the taken actions


class Agent(NamedTuple):
    network: QNetwork
    init: Callable[[jax.Array, jax.Array], AgentState]  # (key, example obs [D])
    act: Callable[..., tuple[jax.Array, jax.Array, jax.Array]]  # (key, params, obs, ε)
    learn: Callable[[AgentState, Transition], tuple[AgentState, UpdateMetrics]]
    skip_learn: Callable[[AgentState], tuple[AgentState, UpdateMetrics]]
    copy_targets: Callable[[AgentState], AgentState]


def make_agent(config: Config, num_actions: int) -> Agent:
    """NPV-DQN (two horizons) or DQN (one), as the config says; all functions unbatched."""
    network = make_q_network(num_actions, config.hidden, num_horizons=config.num_horizons,
                             layout=config.layout)
    optimizer = optax.adam(config.lr)
    gammas = jnp.asarray(config.gammas, jnp.float32)  # [H]
    # Every variant is chosen here, once: the functions below never look at a name.
    short_probability = selection.make_short_probability(
        k=config.k, rule=config.rule, ambiguity=config.ambiguity, gamma=config.gamma,
        gamma_short=config.gamma_short, tau=config.tau) if config.num_horizons == 2 else None
    select = selection.make_selector(short_probability)
    td_loss = losses.loss_function(config.loss, huber_delta=config.huber_delta)

    def init(key, obs) -> AgentState:
        params = network.init(key, obs)
        return AgentState(params, params, optimizer.init(params))

    def act(key, params, obs, epsilon):
        """(action, took_short, differed) for one observation [D]."""
        q = network.apply(params, obs)  # [H, A]
        return select(key, q[0], q[1] if config.num_horizons == 2 else None, epsilon)

    def q_targets(batch: Transition, target_params, params):
        """Each head's target r + γᵢ max Q̂ᵢ(s'), [H, B], and the target values [H, B, A]."""
        q_next = network.apply(target_params, batch.next_obs)  # [H, B, A]
        per_transition = jax.vmap(
            lambda r, d, qt, g: losses.q_learning_target(r, d, qt, gamma=g),
            in_axes=(0, 0, 0, None))
        per_head = jax.vmap(per_transition, in_axes=(None, None, 0, 0))
        return per_head(batch.reward, batch.terminated, q_next, gammas), q_next  # [H, B]

    def double_q_targets(batch: Transition, target_params, params):
        """Double DQN: each head's action by its online network, its value by its target."""
        q_next = network.apply(target_params, batch.next_obs)  # [H, B, A]
        q_next_online = network.apply(params, batch.next_obs)  # [H, B, A]
        per_transition = jax.vmap(
            lambda r, d, qt, qo, g: losses.double_q_learning_target(r, d, qt, qo, gamma=g),
            in_axes=(0, 0, 0, 0, None))
        per_head = jax.vmap(per_transition, in_axes=(None, None, 0, 0, 0))
        return per_head(batch.reward, batch.terminated, q_next, q_next_online, gammas), q_next

    td_targets = double_q_targets if config.double_q else q_targets

    def learn(agent: AgentState, batch: Transition) -> tuple[AgentState, UpdateMetrics]:
        """One gradient step of every horizon on the same minibatch, each towards its own γ."""
        targets, q_next = td_targets(batch, agent.target_params, agent.params)

        def loss_fn(params):
            q = network.apply(params, batch.obs)  # [H, B, A]
            q_taken = jnp.take_along_axis(q, batch.action[None, :, None], axis=-1)[..., 0]
            per_head = td_loss(q_taken, targets).mean(axis=1)  # [H]
            # Separate networks share no parameter, so the summed loss trains each on its own
            # loss; Adam is elementwise, so one Adam over both is two independent Adams.
            return per_head.sum(), (per_head, q_taken.mean(axis=1))

        grads, (per_head, q_mean) = jax.grad(loss_fn, has_aux=True)(agent.params)
        updates, opt_state = optimizer.update(grads, agent.opt_state, agent.params)
        params = optax.apply_updates(agent.params, updates)
        not_done = 1.0 - batch.terminated.astype(jnp.float32)
        same_q_short = batch.reward + config.gamma_short * not_done * q_next[0].max(axis=-1)
        metrics = UpdateMetrics(jnp.bool_(True), per_head, targets.var(axis=1),
                                same_q_short.var(), q_mean)
        return agent.replace(params=params, opt_state=opt_state), metrics

    def skip_learn(agent: AgentState) -> tuple[AgentState, UpdateMetrics]:
        zeros = jnp.zeros((config.num_horizons,), jnp.float32)
        return agent, UpdateMetrics(jnp.bool_(False), zeros, zeros, jnp.float32(0), zeros)

    def copy_targets(agent: AgentState) -> AgentState:
        return agent.replace(target_params=agent.params)

    return Agent(network, init, act, learn, skip_learn, copy_targets)
