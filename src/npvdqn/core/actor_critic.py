"""The actor-critic learner: PPO for discrete actions, with a critic head per discount.

`make_rollout_member(config, num_actions)` returns a `RolloutMember`: pure, unbatched functions
that the rollout runner (`npvdqn.runners.rollout`) calls around its environments — `sample`
an action in one state, `act` greedily (evaluations, saved agents), and `learn` from a whole
rollout of `num_steps` steps of `num_envs` environments. PPO is the one member today; a
member that learns from rollouts without replay (PQN's λ-returns over epochs of minibatches)
is another `RolloutMember` built here, with the same runner.

The network (`make_actor_critic`) keeps PureJaxRL's `ppo.py` design: an actor MLP and a critic
MLP, orthogonal initialisation (√2 hidden, 0.01 for the logits, 1 for the value), tanh. With
H discounts the critic has H value heads and, for the acting rules where a short policy acts
(`npv`, `mix`), the actor has a head per horizon too (`ppo.num_actor_heads`); `separate` gives
each head its own MLP, `shared` one trunk per role with a head each.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, NamedTuple

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from npvdqn.config import Config
from npvdqn.core import ppo
from npvdqn.core.selection import make_short_probability


class Rollout(NamedTuple):
    """`num_steps` steps of a seed's `num_envs` environments, [T, N, ...]."""

    obs: jax.Array  # [T, N, D] the observation acted on
    action: jax.Array  # [T, N] int32
    reward: jax.Array  # [T, N] float32
    terminated: jax.Array  # [T, N] bool
    truncated: jax.Array  # [T, N] bool
    next_obs: jax.Array  # [T, N, D] the true next observation (also at a time limit)


class PPOMetrics(NamedTuple):
    """Of one update (one rollout's epochs of minibatches); meaningful where `updated`. The head
    metrics carry the names of DQN's `UpdateMetrics`, so the train log and the divergence
    watch read both alike."""

    updated: jax.Array  # bool
    loss: jax.Array  # [H] each critic head's value loss, mean over the update's minibatches
    target_var: jax.Array  # [H] variance over the rollout of each head's GAE return target
    q_mean: jax.Array  # [H] each critic head's mean value V(s) over the rollout
    policy_loss: jax.Array  # the clipped objective's loss, summed over actor heads
    entropy: jax.Array  # the policies' mean entropy, mean over actor heads


PPO_SHARED_METRICS = ("policy_loss", "entropy")
"""The `PPOMetrics` with one number per update (besides the head metrics and `updated`)."""


@flax.struct.dataclass
class ActorCriticState:
    params: Any
    opt_state: Any


class RolloutMember(NamedTuple):
    """A learner of the rollout runner: its rollout's shape and its pure functions."""

    num_envs: int
    num_steps: int
    init: Callable[[jax.Array, jax.Array], ActorCriticState]  # (key, example obs [D])
    # (key, params, obs [D], the global vector step) -> (action, head, differed)
    sample: Callable[..., tuple[jax.Array, jax.Array, jax.Array]]
    act: Callable[..., tuple[jax.Array, jax.Array, jax.Array]]  # greedy: (key, params, obs, ε)
    learn: Callable[[ActorCriticState, Rollout, jax.Array], tuple[ActorCriticState, Any]]
    skip_learn: Callable[[ActorCriticState], tuple[ActorCriticState, Any]]


class MLP(nn.Module):
    """PureJaxRL's actor or critic MLP: orthogonal(√2) hidden layers, an orthogonal(`scale`)
    linear output, zero biases."""

    hidden: Sequence[int]
    num_outputs: int
    activation: str
    scale: float

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = nn.tanh if self.activation == "tanh" else nn.relu
        for width in self.hidden:
            x = act(nn.Dense(width, kernel_init=nn.initializers.orthogonal(np.sqrt(2)),
                             bias_init=nn.initializers.zeros)(x))
        return nn.Dense(self.num_outputs, kernel_init=nn.initializers.orthogonal(self.scale),
                        bias_init=nn.initializers.zeros)(x)


class ActorCriticNetwork(NamedTuple):
    init: Callable[[jax.Array, jax.Array], Any]
    apply: Callable[[Any, jax.Array], tuple[jax.Array, jax.Array]]  # -> ([P, ..., A], [H, ...])


def _heads(hidden, outputs: int, heads: int, *, activation: str, scale: float, layout: str):
    """(init, apply -> [heads, ..., outputs]) of one role's heads in `layout`."""
    if layout == "separate":
        mlp = MLP(tuple(hidden), outputs, activation, scale)
        return (lambda key, obs: jax.vmap(mlp.init, in_axes=(0, None))(
                    jax.random.split(key, heads), obs),
                lambda params, obs: jax.vmap(mlp.apply, in_axes=(0, None))(params, obs))
    mlp = MLP(tuple(hidden), outputs * heads, activation, scale)

    def apply(params, obs):
        out = mlp.apply(params, obs)  # [..., heads * outputs]
        return jnp.moveaxis(out.reshape(*out.shape[:-1], heads, outputs), -2, 0)

    return mlp.init, apply


def make_actor_critic(num_actions: int, hidden: Sequence[int], *, actor_heads: int,
                      critic_heads: int, activation: str = "tanh",
                      layout: str = "separate") -> ActorCriticNetwork:
    """`apply(params, obs [..., D]) -> (logits [P, ..., A], values [H, ...])`, long first."""
    actor_init, actor_apply = _heads(hidden, num_actions, actor_heads, activation=activation,
                                     scale=0.01, layout=layout)
    critic_init, critic_apply = _heads(hidden, 1, critic_heads, activation=activation,
                                       scale=1.0, layout=layout)

    def init(key, obs):
        actor_key, critic_key = jax.random.split(key)
        return {"actor": actor_init(actor_key, obs), "critic": critic_init(critic_key, obs)}

    def apply(params, obs):
        return actor_apply(params["actor"], obs), critic_apply(params["critic"], obs)[..., 0]

    return ActorCriticNetwork(init, apply)


def make_optimizer(config: Config) -> optax.GradientTransformation:
    """PureJaxRL's: the global norm clipped, then Adam (ε 1e-5) at `ppo_lr`, annealed linearly
    per update (its `linear_schedule`: constant over an update's epochs × minibatches)."""
    steps_per_update = config.ppo_epochs * config.ppo_minibatches

    def linear_schedule(count):
        return config.ppo_lr * (1.0 - (count // steps_per_update) / config.ppo_updates)

    rate = linear_schedule if config.ppo_anneal_lr else config.ppo_lr
    return optax.chain(optax.clip_by_global_norm(config.ppo_max_grad_norm),
                       optax.adam(learning_rate=rate, eps=1e-5))


class _Batch(NamedTuple):
    """A rollout flattened to B = T·N samples, what the minibatches are cut from."""

    obs: jax.Array  # [B, D]
    action: jax.Array  # [B]
    old_log_prob: jax.Array  # [B, P]
    old_value: jax.Array  # [B, H]
    advantage: jax.Array  # [B, P] each actor head's horizon's
    target: jax.Array  # [B, H]


def make_rollout_member(config: Config, num_actions: int) -> RolloutMember:
    """PPO (`ppo`, or `npv-ppo` with a critic per discount), its acting rule chosen once."""
    num_heads = config.num_horizons
    actor_heads = ppo.num_actor_heads(config.acting, num_heads)
    network = make_actor_critic(num_actions, config.ppo_hidden, actor_heads=actor_heads,
                                critic_heads=num_heads, activation=config.ppo_activation,
                                layout=config.layout)
    optimizer = make_optimizer(config)
    probability = make_short_probability(
        k=config.k, rule=config.rule, ambiguity=config.ambiguity, gamma=config.gamma,
        gamma_short=config.gamma_short[0], tau=config.tau)
    selector = partial(ppo.make_policy_selector, acting=config.acting,
                       gammas=config.gammas[:actor_heads], probability=probability,
                       measure=config.ambiguity, tau=config.tau, mix_p=config.mix_p,
                       perturb_p=config.perturb_p)
    sample_select, greedy_select = selector(greedy=False), selector(greedy=True)
    minibatch_loss = make_minibatch_loss(config, network)

    def init(key, obs) -> ActorCriticState:
        params = network.init(key, obs)
        return ActorCriticState(params, optimizer.init(params))

    def sample(key, params, obs, vector_step):
        """The behaviour policy's (action, actor head that acted, differed) in one state [D];
        the vector step is unused (PPO samples its policy, with no schedule)."""
        return sample_select(key, network.apply(params, obs)[0])

    def act(key, params, obs, epsilon):
        """The greedy (mode) action in one state, the selector kept; ε is unused (the greedy
        loop's signature)."""
        return greedy_select(key, network.apply(params, obs)[0])

    def minibatch_step(state: ActorCriticState, minibatch: _Batch):
        grads, metrics = jax.grad(minibatch_loss, has_aux=True)(state.params, minibatch)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        return ActorCriticState(optax.apply_updates(state.params, updates), opt_state), metrics

    def epoch(carry, epoch_key):
        state, batch = carry
        order = jax.random.permutation(epoch_key, batch.obs.shape[0])
        minibatches = jax.tree.map(
            lambda x: x[order].reshape(config.ppo_minibatches, -1, *x.shape[1:]), batch)
        state, metrics = jax.lax.scan(minibatch_step, state, minibatches)
        return (state, batch), metrics

    def learn(state: ActorCriticState, rollout: Rollout, key) -> tuple[ActorCriticState,
                                                                        PPOMetrics]:
        """One update: every head's GAE, then `ppo_epochs` passes of `ppo_minibatches`."""
        batch, targets, values = rollout_batch(config, network, state.params, rollout,
                                               actor_heads=actor_heads)
        (state, _), (value_loss, policy_loss, entropy) = jax.lax.scan(
            epoch, (state, batch), jax.random.split(key, config.ppo_epochs))
        return state, PPOMetrics(jnp.bool_(True), value_loss.mean(axis=(0, 1)),
                                 targets.var(axis=(1, 2)), values.mean(axis=(1, 2)),
                                 policy_loss.mean(), entropy.mean())

    def skip_learn(state: ActorCriticState) -> tuple[ActorCriticState, PPOMetrics]:
        zeros = jnp.zeros((num_heads,), jnp.float32)
        return state, PPOMetrics(jnp.bool_(False), zeros, zeros, zeros, jnp.float32(0),
                                 jnp.float32(0))

    return RolloutMember(config.ppo_num_envs, config.ppo_num_steps, init, sample, act, learn,
                         skip_learn)


def rollout_batch(config: Config, network: ActorCriticNetwork, params, rollout: Rollout, *,
                  actor_heads: int) -> tuple[_Batch, jax.Array, jax.Array]:
    """The rollout as one batch of B = T·N samples, with every head's GAE (its own discount):
    (batch, return targets [H, T, N], values [H, T, N]). The old log-probabilities and values
    are those of the parameters that acted (no update happens inside a rollout)."""
    logits, values = network.apply(params, rollout.obs)  # [P, T, N, A], [H, T, N]
    _, next_values = network.apply(params, rollout.next_obs)  # [H, T, N]
    old_log_prob = ppo.log_prob_of(logits, rollout.action[None])  # [P, T, N]

    def head_advantages(gamma, value, next_value):  # one head's GAE, each env's column
        along_time = partial(ppo.gae, gamma=gamma, lambda_=config.ppo_gae_lambda)
        return jax.vmap(along_time, in_axes=1, out_axes=1)(
            rollout.reward, rollout.terminated, rollout.truncated, value, next_value)

    gammas = jnp.asarray(config.gammas, jnp.float32)
    advantages = jax.vmap(head_advantages)(gammas, values, next_values)  # [H, T, N]
    targets = advantages + values

    def samples(x):  # [K, T, N] -> [T·N, K]
        return x.reshape(x.shape[0], -1).T

    batch = _Batch(rollout.obs.reshape(-1, rollout.obs.shape[-1]), rollout.action.reshape(-1),
                   samples(old_log_prob), samples(values), samples(advantages[:actor_heads]),
                   samples(targets))
    return batch, targets, values


def make_minibatch_loss(config: Config, network: ActorCriticNetwork) -> Callable:
    """`loss(params, minibatch) -> (total, (value losses [H], policy loss, entropy))`:
    PureJaxRL's total, the clipped objective of each actor head on its horizon's normalised
    advantage plus `ppo_vf_coef` times each critic head's clipped value loss, minus
    `ppo_ent_coef` times each policy's entropy."""
    surrogate = jax.vmap(partial(ppo.clipped_surrogate_loss, clip_eps=config.ppo_clip_eps))
    value_loss = jax.vmap(partial(ppo.clipped_value_loss, clip_eps=config.ppo_clip_eps))

    def loss(params, minibatch: _Batch):
        logits, values = network.apply(params, minibatch.obs)  # [P, b, A], [H, b]
        log_prob = ppo.log_prob_of(logits, minibatch.action[None])  # [P, b]
        advantage = jax.vmap(ppo.normalized)(minibatch.advantage.T)  # [P, b]
        policy = surrogate(log_prob, minibatch.old_log_prob.T, advantage).sum()
        values_loss = value_loss(values, minibatch.old_value.T, minibatch.target.T)  # [H]
        entropy = ppo.entropy(logits).mean(axis=1)  # [P]
        total = (policy + config.ppo_vf_coef * values_loss.sum()
                 - config.ppo_ent_coef * entropy.sum())
        return total, (values_loss, policy, entropy.mean())

    return loss
