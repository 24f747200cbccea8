"""PPO's maths for discrete actions, with a critic per discount: GAE, the clipped surrogate, the
clipped value loss, the entropy, and the two-horizon selector over policies.

Small pure functions in rlax's manner: unbatched where they walk a trajectory (`gae`, [T] of one
environment: `jax.vmap` it over environments and heads), elementwise means over a minibatch
elsewhere. Each docstring names its equation. The losses follow PureJaxRL's `ppo.py` (the
reference design: docs/family.md), with one difference that is a decision (docs/decisions.md):
a time limit is a truncation, so `gae` bootstraps through it from the value of the true final
observation, and only a termination cuts the bootstrap.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp

from npvdqn.core.selection import candidate, perturbed


def gae(reward_t: jax.Array, terminated_t: jax.Array, truncated_t: jax.Array,
        value_tm1: jax.Array, value_t: jax.Array, *, gamma, lambda_) -> jax.Array:
    """Generalized advantage estimates of one environment's rollout (Schulman et al. 2016,
    eq. 16, computed backwards as A_t = δ_t + γλ A_{t+1}).

    δ_t = r_t + γ (1 − terminated_t) V(s'_t) − V(s_t), with s'_t the true next observation
    (also at a time limit: a truncation bootstraps); the trace A_{t+1} is cut where the episode
    ended either way (the rollout's next step belongs to the next episode) and after the last
    step. `jnp.where` keeps the target finite whatever V(s'_t) is at a termination.

    Args:
      reward_t: r_t, [T].
      terminated_t, truncated_t: how step t ended, [T] bool.
      value_tm1: V(s_t), the critic's value of the observation acted on, [T].
      value_t: V(s'_t), its value of the true next observation, [T].
      gamma: this critic's discount; lambda_: GAE's λ (keyword-only, so they cannot swap).

    Returns:
      A_t, [T]; the critic's target is A_t + V(s_t).
    """
    bootstrap = jnp.where(terminated_t, 0.0, gamma * value_t)
    delta = reward_t + bootstrap - value_tm1
    continues = ~(terminated_t | truncated_t)

    def backwards(next_advantage, step):
        delta_t, continues_t = step
        advantage = delta_t + jnp.where(continues_t, gamma * lambda_ * next_advantage, 0.0)
        return advantage, advantage

    _, advantages = jax.lax.scan(backwards, jnp.zeros((), delta.dtype), (delta, continues),
                                 reverse=True)
    return advantages


def normalized(advantage: jax.Array) -> jax.Array:
    """(A − mean A) / (std A + 1e-8) over a minibatch, as PureJaxRL's `ppo.py` does."""
    return (advantage - advantage.mean()) / (advantage.std() + 1e-8)


def clipped_surrogate_loss(log_prob: jax.Array, old_log_prob: jax.Array, advantage: jax.Array,
                           *, clip_eps: float) -> jax.Array:
    """PPO's clipped objective, negated to a loss (Schulman et al. 2017, eq. 7):
    −mean min(ρ A, clip(ρ, 1 − ε, 1 + ε) A), with ρ = π(a|s) / π_old(a|s) = exp(log π − log π_old).

    Args: per-sample [B] log-probabilities of the taken actions now and when they were taken,
    and their advantages (normalised or not: the caller's choice); `clip_eps` ε.
    """
    ratio = jnp.exp(log_prob - old_log_prob)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return -jnp.minimum(ratio * advantage, clipped * advantage).mean()


def clipped_value_loss(value: jax.Array, old_value: jax.Array, target: jax.Array, *,
                       clip_eps: float) -> jax.Array:
    """The value loss of PPO's reference code (OpenAI baselines' ppo2, PureJaxRL's `ppo.py`):
    ½ mean max((V − R)², (V_old + clip(V − V_old, −ε, ε) − R)²), all [B]."""
    clipped = old_value + jnp.clip(value - old_value, -clip_eps, clip_eps)
    return 0.5 * jnp.maximum(jnp.square(value - target), jnp.square(clipped - target)).mean()


def entropy(logits: jax.Array) -> jax.Array:
    """The entropy −Σ_a π(a) log π(a) of the policy softmax(logits): [..., A] -> [...]."""
    log_p = jax.nn.log_softmax(logits)
    return -(jnp.exp(log_p) * log_p).sum(axis=-1)


def log_prob_of(logits: jax.Array, action: jax.Array) -> jax.Array:
    """log π(action) under softmax(logits): logits [..., A], action [...] int -> [...]."""
    log_p = jax.nn.log_softmax(logits)
    return jnp.take_along_axis(log_p, action[..., None], axis=-1)[..., 0]


# ---------------------------------------------------------------- acting over horizons

PolicySelect = Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array, jax.Array]]


def make_policy_selector(*, acting: str, gammas: Sequence[float], greedy: bool,
                         probability: Callable[..., jax.Array] | None = None,
                         measure: str = "range", tau: float = 1.0, mix_p: float = 0.0,
                         perturb_p: float = 0.0) -> PolicySelect:
    """`select(key, logits [P, A]) -> (action, head, differed)` for one state, over the actor
    heads (long first), chosen once for `acting` (docs/decisions.md, "PPO's two horizons"):

    - every head's own action is a draw from its policy (`greedy`: its mode, the evaluations');
    - `npv`: eq. 10–11 read on the policies' log-probabilities: the candidate short head
      (`selection.candidate`, the least ambiguous) acts with probability
      `probability(log π_long, log π_candidate, its gamma)`, else the long head does;
    - `mix`: the candidate acts with the fixed probability `mix_p`;
    - `largest` (one actor head): the long policy always acts;
    - `perturb` (one actor head): the long policy's action, except that with probability
      `perturb_p` a uniformly random other action.

    `head` is the actor head whose action was taken (0: the long one); `differed` is whether
    the action taken is not the long policy's own action at this step (its draw, with the
    same key as if it had acted alone; its mode when `greedy`): the rate DQN runs record.
    """
    def own_action(key, logits):
        if greedy:
            return jnp.argmax(logits).astype(jnp.int32)
        return jax.random.categorical(key, logits).astype(jnp.int32)

    def largest(key, logits):
        long_key, _, _ = jax.random.split(key, 3)
        return own_action(long_key, logits[0]), jnp.int32(0)

    def perturb(key, logits):
        long_key, _, choice_key = jax.random.split(key, 3)
        long_action = own_action(long_key, logits[0])
        return perturbed(choice_key, long_action, logits.shape[-1], p=perturb_p), jnp.int32(0)

    def candidate_or_long(key, logits):
        long_key, short_key, choice_key = jax.random.split(key, 3)
        log_p = jax.nn.log_softmax(logits)  # [P, A]
        index, log_p_candidate, candidate_gamma = candidate(log_p, gammas, measure=measure,
                                                            tau=tau)
        p = probability(log_p[0], log_p_candidate, candidate_gamma) if acting == "npv" else mix_p
        takes = jax.random.bernoulli(choice_key, p)
        action = jnp.where(takes, own_action(short_key, log_p_candidate),
                           own_action(long_key, log_p[0]))
        return action, jnp.where(takes, index + 1, 0).astype(jnp.int32)

    choose = {"npv": candidate_or_long, "mix": candidate_or_long, "largest": largest,
              "perturb": perturb}[acting if len(gammas) > 1 or acting == "perturb" else "largest"]

    def select(key, logits):
        action, head = choose(key, logits)
        long_key = jax.random.split(key, 3)[0]
        differed = action != own_action(long_key, logits[0])
        return action, head, differed

    return select


ACTOR_HEADS_ACTING = ("npv", "mix")
"""The acting rules that need an actor head per horizon (the others act from the long one)."""


def num_actor_heads(acting: str, num_horizons: int) -> int:
    """Actor heads: one per horizon where a short policy may act (`npv`, `mix`), else one."""
    return num_horizons if acting in ACTOR_HEADS_ACTING else 1

