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
from npvdqn.core import distributional, losses, replay, schedules, selection, targets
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


HEAD_METRICS = ("loss", "target_var", "q_mean")
"""The `UpdateMetrics` fields with a horizon axis [H] (long first), in field order."""
SHARED_METRICS = tuple(name for name in UpdateMetrics._fields
                       if name not in HEAD_METRICS and name != "updated")
"""The other metrics: one number per gradient step (`updated` aside, a flag)."""


class Noise(NamedTuple):
    """The noise keys of one gradient step's forward passes (all None without noisy layers):
    the online values, the target values and Double DQN's online choice at the next state."""

    online: Any
    target: Any
    online_next: Any


def noise_keys(key: jax.Array | None) -> Noise:
    """A gradient step's `Noise` from its one key (None: no noise)."""
    return Noise(None, None, None) if key is None else Noise(*jax.random.split(key, 3))


class Agent(NamedTuple):
    network: QNetwork
    init: Callable[[jax.Array, jax.Array], AgentState]  # (key, example obs [D])
    act: Callable[..., tuple[jax.Array, jax.Array, jax.Array]]  # (key, params, obs, ε)
    # (state, batch, importance weights [B] or None, step, noise key or None)
    #   -> (state, metrics, |TD error| [H, B]; a distributional head's loss stands for it)
    learn: Callable[..., tuple[AgentState, UpdateMetrics, jax.Array]]
    skip_learn: Callable[[AgentState], tuple[AgentState, UpdateMetrics]]
    copy_targets: Callable[[AgentState], AgentState]


def make_agent(config: Config, num_actions: int) -> Agent:
    """DQN (one head) or NPV-DQN (1 + len(gamma_short) heads, long first), with the acting rule,
    network, targets and loss the config names, each chosen here once; all functions
    unbatched. `learn` takes a `Transition` batch for 1-step targets, a `replay.Window` batch
    for n-step ones (config.n_step > 1), the 0-based step it follows (the discount schedule's)
    and, with noisy layers, the step's noise key."""
    head = None if config.distributional == "none" else distributional.make_head(config)
    network = make_q_network(num_actions, config.hidden, num_horizons=config.num_horizons,
                             layout=config.layout, dueling=config.dueling,
                             atoms=head and head.atoms,
                             noisy_sigma0=config.noisy_sigma0 if config.noisy else None)
    expected = (lambda q: q) if head is None else head.expected  # -> Q [H, ..., A]
    optimizer = optax.adam(config.lr)
    # Every variant is chosen here, once: the functions below never look at a name.
    select = selection.selector_for(config)
    discounts = schedules.make_discounts(config)
    if head is None:
        learn = make_learn(config, network, optimizer, make_td_targets(config, network),
                           discounts)
    else:
        learn = make_distributional_learn(config, network, optimizer, head, discounts)
    # With noisy layers the act key also draws the network's noise (no other config's key
    # stream changes).
    acting_keys = (lambda key: tuple(jax.random.split(key))) if config.noisy else (
        lambda key: (key, None))

    def init(key, obs) -> AgentState:
        params = network.init(key, obs)
        return AgentState(params, params, optimizer.init(params))

    def act(key, params, obs, epsilon):
        """(action, head that acted, differed from argmax Q) for one observation [D]; a
        distributional head acts through its expected Q."""
        key, noise = acting_keys(key)
        return select(key, expected(network.apply(params, obs, noise)), epsilon)  # q: [H, A]

    def skip_learn(agent: AgentState) -> tuple[AgentState, UpdateMetrics]:
        zeros = jnp.zeros((config.num_horizons,), jnp.float32)
        return agent, UpdateMetrics(jnp.bool_(False), zeros, zeros, jnp.float32(0), zeros)

    def copy_targets(agent: AgentState) -> AgentState:
        return agent.replace(target_params=agent.params)

    return Agent(network, init, act, learn, skip_learn, copy_targets)


# (batch, target params, online params, discounts [H], noise)
#   -> (targets [H, B], target-network values [H, B, A])
TDTargets = Callable[[Any, Any, Any, jax.Array, Noise], tuple[jax.Array, jax.Array]]


def make_td_targets(config: Config, network: QNetwork) -> TDTargets:
    """The config's TD targets of every head (`core.targets`), from a `Transition` batch
    (1-step) or a `replay.Window` batch (config.n_step > 1), chosen once."""

    def one_step(batch: Transition, target_params, params, gammas, noise: Noise):
        q_next = network.apply(target_params, batch.next_obs, noise.target)  # [H, B, A]
        return targets.one_step_targets(batch.reward, batch.terminated, q_next,
                                        gammas=gammas), q_next

    def double_q(batch: Transition, target_params, params, gammas, noise: Noise):
        q_next = network.apply(target_params, batch.next_obs, noise.target)  # [H, B, A]
        q_next_online = network.apply(params, batch.next_obs, noise.online_next)  # [H, B, A]
        return targets.double_q_targets(batch.reward, batch.terminated, q_next, q_next_online,
                                        gammas=gammas), q_next

    def n_step(batch: replay.Window, target_params, params, gammas, noise: Noise):
        boot_obs = targets.window_end_observations(batch.next_obs, batch.terminated,
                                                   batch.truncated)  # [B, D]
        q_next = network.apply(target_params, boot_obs, noise.target)  # [H, B, A]
        online = (network.apply(params, boot_obs, noise.online_next) if config.double_q
                  else None)
        values = targets.bootstrap_values(q_next, online)  # [H, B]
        return targets.n_step_targets(batch.reward, batch.terminated, batch.truncated, values,
                                      gammas=gammas), q_next

    if config.n_step > 1:
        return n_step
    return double_q if config.double_q else one_step


Learn = Callable[..., tuple[AgentState, UpdateMetrics, jax.Array]]


def make_learn(config: Config, network: QNetwork, optimizer: optax.GradientTransformation,
               td_targets: TDTargets, discounts: Callable[[jax.Array], jax.Array]) -> Learn:
    """The agent's gradient step (`Agent.learn`) towards `td_targets`, with the config's loss
    and each head's discount `discounts(step)` [H]."""
    td_loss = losses.loss_function(config.loss, huber_delta=config.huber_delta)

    def learn(agent: AgentState, batch, weights=None, step=0, noise=None
              ) -> tuple[AgentState, UpdateMetrics, jax.Array]:
        """One gradient step of every horizon on the same minibatch, each towards its own γ;
        with importance `weights` [B] (prioritized replay) each transition's loss is weighed."""
        noise = noise_keys(noise)
        y, q_next = td_targets(batch, agent.target_params, agent.params, discounts(step),
                               noise)  # [H, B], [H, B, A]

        def loss_fn(params):
            q = network.apply(params, batch.obs, noise.online)  # [H, B, A]
            q_taken = jnp.take_along_axis(q, batch.action[None, :, None], axis=-1)[..., 0]
            elementwise = td_loss(q_taken, y)  # [H, B]
            if weights is not None:
                elementwise = elementwise * weights
            per_head = elementwise.mean(axis=1)  # [H]
            # Separate networks share no parameter, so the summed loss trains each on its own
            # loss; Adam is elementwise, so one Adam over all is independent Adams.
            return per_head.sum(), (per_head, q_taken.mean(axis=1), y - q_taken)

        grads, (per_head, q_mean, td_error) = jax.grad(loss_fn, has_aux=True)(agent.params)
        updates, opt_state = optimizer.update(grads, agent.opt_state, agent.params)
        params = optax.apply_updates(agent.params, updates)
        metrics = UpdateMetrics(jnp.bool_(True), per_head, y.var(axis=1),
                                same_q_short_variance(config, batch, q_next), q_mean)
        return (agent.replace(params=params, opt_state=opt_state), metrics,
                jnp.abs(jax.lax.stop_gradient(td_error)))

    return learn


def make_distributional_learn(config: Config, network: QNetwork,
                              optimizer: optax.GradientTransformation, head: distributional.Head,
                              discounts: Callable[[jax.Array], jax.Array]) -> Learn:
    """`make_learn` for distributional heads: each head's target distribution at the window's
    end (the next action the argmax of its expected Q, by the online network with Double DQN),
    moved by its own discount; the head's own loss, which also stands for the |TD error| that
    sets PER's priorities (Rainbow's: the cross-entropy for C51)."""

    def learn(agent: AgentState, batch, weights=None, step=0, noise=None
              ) -> tuple[AgentState, UpdateMetrics, jax.Array]:
        noise = noise_keys(noise)
        windows = batch if config.n_step > 1 else replay.as_window(batch)  # [B, n]
        reward_sum, discount = targets.n_step_returns(
            windows.reward, windows.terminated, windows.truncated, gammas=discounts(step))
        boot_obs = targets.window_end_observations(windows.next_obs, windows.terminated,
                                                   windows.truncated)  # [B, D]
        next_target = network.apply(agent.target_params, boot_obs, noise.target)  # [H,B,A,Z]
        q_next = head.expected(next_target)  # [H, B, A]
        chooser = (head.expected(network.apply(agent.params, boot_obs, noise.online_next))
                   if config.double_q else q_next)
        chosen = jnp.argmax(chooser, axis=-1)[..., None, None]  # [H, B, 1, 1]
        next_chosen = jnp.take_along_axis(next_target, chosen, axis=-2)[..., 0, :]  # [H, B, Z]
        target = head.target(reward_sum, discount, next_chosen)  # [H, B, Z]

        def loss_fn(params):
            outputs = network.apply(params, windows.obs, noise.online)  # [H, B, A, Z]
            taken = jnp.take_along_axis(outputs, windows.action[None, :, None, None],
                                        axis=-2)[..., 0, :]  # [H, B, Z]
            elementwise = head.loss(taken, target)  # [H, B]
            weighted = elementwise if weights is None else elementwise * weights
            per_head = weighted.mean(axis=1)  # [H]
            q_taken = head.expected(taken)  # [H, B]
            return per_head.sum(), (per_head, q_taken.mean(axis=1), elementwise)

        grads, (per_head, q_mean, elementwise) = jax.grad(loss_fn, has_aux=True)(agent.params)
        updates, opt_state = optimizer.update(grads, agent.opt_state, agent.params)
        params = optax.apply_updates(agent.params, updates)
        metrics = UpdateMetrics(jnp.bool_(True), per_head, head.target_mean(target).var(axis=1),
                                same_q_short_variance(config, batch, q_next), q_mean)
        return (agent.replace(params=params, opt_state=opt_state), metrics,
                jax.lax.stop_gradient(elementwise))

    return learn


def same_q_short_variance(config: Config, batch, q_next: jax.Array) -> jax.Array:
    """Var[r + γ'₁ max Q̂(s')] with the long head's target values (Propositions 1-2); with
    n-step windows, of the first reward plus γ'₁ times the bootstrap at the window's end
    (a proxy, not the propositions' 1-step quantity)."""
    reward, terminated = ((batch.reward, batch.terminated) if config.n_step == 1 else
                          (batch.reward[:, 0], batch.terminated[:, 0]))
    not_done = 1.0 - terminated.astype(jnp.float32)
    same_q_short = reward + config.gamma_short[0] * not_done * q_next[0].max(axis=-1)
    return same_q_short.var()
