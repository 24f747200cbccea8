"""NPV-DQN's action selector: how ambiguous a Q-vector's maximum is, and which network acts.

The paper (Algorithm 2) keeps a long-horizon action-value function Q (discount `gamma`) and a
short-horizon one Q' (discount `gamma_short`). When Q' has the clearer maximum, the agent
takes `argmax Q'` with a probability P (eq. 10), built from an ambiguity measure of each
Q-vector (eq. 11). The decisions of docs/decisions.md are implemented here:

- ratio with all values equal (0/0 in the paper) is 1: every action ties;
- with one action, every ambiguity measure is 1 (there is nothing to choose between);
- two rules for P: `"paper"` (eq. 10 as printed) and `"intent"` (what the text describes);
- two ambiguity measures: `"range"` (eq. 11, the default) and `"gap"`, which, unlike eq. 11,
  is informative with two actions.

Ties between greedy actions are broken by `jnp.argmax`, i.e. towards the lowest index.

Functions reduce the last (action) axis and accept any leading batch shape, except
`select_action`, which acts in one state and is meant to be `jax.vmap`-ed.
"""

import functools
from collections.abc import Callable, Sequence
from typing import TypedDict, Unpack

import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.config import ACTINGS, AMBIGUITIES, RULES

AMBIGUITY_MEASURES = AMBIGUITIES
SELECTION_RULES = RULES


def _as_float(q: jax.Array) -> jax.Array:
    q = jnp.asarray(q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.float32)
    return q


def _check_has_action_axis(q: jax.Array, name: str) -> None:
    if q.ndim < 1 or q.shape[-1] < 1:
        raise ValueError(f"{name} must have a non-empty last (action) axis, got shape {q.shape}.")


def _check_measure(measure: str) -> None:
    if measure not in AMBIGUITY_MEASURES:
        raise ValueError(f"ambiguity measure must be one of {AMBIGUITY_MEASURES}, got {measure!r}.")


def _top_two_and_min(q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Returns (max, second-highest, min) over the last axis; `second == max` at a tie."""
    sorted_q = jnp.sort(q, axis=-1)
    return sorted_q[..., -1], sorted_q[..., -2], sorted_q[..., 0]


def ratio(q: jax.Array) -> jax.Array:
    """Eq. 11: `(second(q) - min(q)) / (max(q) - min(q))` over the last axis.

    `second` is the second-highest value counted with multiplicity, so a tie at the top
    gives `second == max` and ratio 1; a clear maximum gives a ratio near 0. Where all
    values are equal (0/0 in the paper) the ratio is 1 (docs/decisions.md), computed with
    a safe denominator so that no NaN appears in either branch. With two actions
    `second == min`, so the ratio is 0 whenever the two values differ. With one action the
    ratio is defined as 1.

    Args:
      q: action values, shape `[..., A]`.

    Returns:
      the ratio in [0, 1], shape `[...]`.
    """
    q = _as_float(q)
    _check_has_action_axis(q, "q")
    if q.shape[-1] == 1:
        return jnp.ones(q.shape[:-1], q.dtype)
    q_max, q_second, q_min = _top_two_and_min(q)
    value_range = q_max - q_min
    has_range = value_range > 0
    safe_range = jnp.where(has_range, value_range, 1.0)
    return jnp.where(has_range, (q_second - q_min) / safe_range, 1.0)


def gap_ambiguity(q: jax.Array, *, gamma: float, tau: float) -> jax.Array:
    """The `gap` measure (docs/decisions.md): `exp(-(1 - gamma) * (max(q) - second(q)) / tau)`.

    1 at a tie at the top, towards 0 for a clear maximum. The factor `(1 - gamma)` turns a
    gap between discounted returns into per-step reward units, so that Q (`gamma`) and Q'
    (`gamma_short`) are compared on one scale; `tau > 0` is the temperature in reward units.
    Unlike eq. 11, it does not vanish identically for two actions. With one action
    `second == max`, so the measure is 1.

    Args:
      q: action values, shape `[..., A]`.
      gamma: the discount factor the values were learnt with.
      tau: temperature, in reward units, > 0.

    Returns:
      the ambiguity in (0, 1], shape `[...]`.
    """
    q = _as_float(q)
    _check_has_action_axis(q, "q")
    if q.shape[-1] == 1:
        return jnp.ones(q.shape[:-1], q.dtype)
    q_max, q_second, _ = _top_two_and_min(q)
    return jnp.exp(-(1.0 - gamma) * (q_max - q_second) / tau)


def range_ambiguity(q: jax.Array, *, gamma: float, tau: float) -> jax.Array:
    """Eq. 11's `ratio(q)`, with the signature every measure shares (`gamma` and `tau` unused)."""
    del gamma, tau
    return ratio(q)


def ambiguity_function(measure: str) -> Callable[..., jax.Array]:
    """The measure named by the config, `fn(q, *, gamma, tau)`, chosen once: `"range"` is eq.
    11's ratio, `"gap"` the gap measure."""
    _check_measure(measure)
    return range_ambiguity if measure == "range" else gap_ambiguity


def ambiguity(q: jax.Array, *, gamma: float, measure: str, tau: float) -> jax.Array:
    """How ambiguous the maximum of `q` is, by the measure `ambiguity_function(measure)`.

    Args:
      q: action values, shape `[..., A]`.
      gamma: the discount factor the values were learnt with (used by `"gap"` only).
      measure: `"range"` or `"gap"`; a Python string (static under `jax.jit`).
      tau: the `"gap"` temperature, in reward units.

    Returns:
      the ambiguity in [0, 1], shape `[...]`; 1 is a tie at the top.
    """
    return ambiguity_function(measure)(q, gamma=gamma, tau=tau)


def make_short_probability(*, k: float, rule: str, ambiguity: str, gamma: float,
                           gamma_short: float, tau: float
                           ) -> Callable[[jax.Array, jax.Array], jax.Array]:
    """`probability(q_long, q_short[, short_gamma])` of `short_probability` with the rule and
    the measure chosen once (the agent builds it in `make_agent`); `k` and the discounts may
    be traced; `short_gamma` (default `gamma_short`) is the discount of the short head asked."""
    if rule not in SELECTION_RULES:
        raise ValueError(f"rule must be one of {SELECTION_RULES}, got {rule!r}.")
    measure = ambiguity_function(ambiguity)
    # eq. 10 as printed puts r' over (r + r'); the text's intent puts r there.
    takes_own = rule == "paper"

    def probability(q_long: jax.Array, q_short: jax.Array, short_gamma=gamma_short
                    ) -> jax.Array:
        r_long = measure(q_long, gamma=gamma, tau=tau)
        r_short = measure(q_short, gamma=short_gamma, tau=tau)
        short_is_clearer = r_short < r_long
        safe_total = jnp.where(short_is_clearer, r_long + r_short, 1.0)
        numerator = r_short if takes_own else r_long
        return jnp.where(short_is_clearer, (numerator / safe_total) ** k, 0.0)

    return probability


class ShortProbabilitySettings(TypedDict):
    """The settings of eq. 10's P, as `make_short_probability` takes them (all required: their
    defaults are the Config's alone); `short_probability` and `select_action` take them too."""

    k: float
    rule: str
    ambiguity: str
    gamma: float
    gamma_short: float
    tau: float


def short_probability(q_long: jax.Array, q_short: jax.Array,
                      **settings: Unpack[ShortProbabilitySettings]) -> jax.Array:
    """Probability of acting with `argmax q_short` (Algorithm 2, eq. 10).

    With `r = ambiguity(q_long; gamma)` and `r' = ambiguity(q_short; gamma_short)`,
    P is 0 unless `r' < r` (Q' has the clearer maximum); otherwise
      - rule `"paper"`, eq. 10 as printed: `P = (1 - r / (r + r'))^k = (r' / (r + r'))^k`,
        which is below `0.5^k` and falls as Q' becomes more decisive;
      - rule `"intent"`, what the paper's text describes: `P = (r / (r + r'))^k`, which rises
        towards 1 as Q' becomes more decisive than Q.
    `r' < r` implies `r + r' > 0`; the denominator is still made safe so that no NaN appears
    in the unselected branch either.

    Args:
      q_long: long-horizon action values Q, shape `[..., A]`.
      q_short: short-horizon action values Q', shape `[..., A]`.
      settings: keyword-only, all required (`ShortProbabilitySettings`):
        k: the exponent, > 0 (2 in the paper); may be traced.
        rule: `"paper"` or `"intent"`; a Python string.
        ambiguity: `"range"` (eq. 11) or `"gap"`; a Python string.
        gamma: Q's discount factor.
        gamma_short: Q''s discount factor.
        tau: the `"gap"` temperature, in reward units.

    Returns:
      P in [0, 1], shape `[...]`.
    """
    return make_short_probability(**settings)(q_long, q_short)


def select_action(key: jax.Array, q_long: jax.Array, q_short: jax.Array | None, epsilon: float,
                  **settings: Unpack[ShortProbabilitySettings]
                  ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """NPV-DQN's ε-greedy action in one state (Algorithm 2); DQN's when `q_short` is None.

    With probability `epsilon` a uniformly random action; otherwise, with probability
    `P = short_probability(...)`, `argmax q_short`, else `argmax q_long`. Greedy ties go to
    the lowest index (`jnp.argmax`). `rule` and `ambiguity` are Python strings (static under
    `jax.jit`); `k`, `epsilon` and the discounts may be traced.

    Args:
      key: a PRNG key.
      q_long: long-horizon action values Q(s, ·), shape `[A]`.
      q_short: short-horizon action values Q'(s, ·), shape `[A]`, or None for plain DQN.
      epsilon: exploration probability in [0, 1].
      settings: eq. 10's, as in `short_probability` (`ShortProbabilitySettings`).

    Returns:
      `(action, took_short, differed)`: the action (int32); whether the Bernoulli draw chose
      Q' (whether or not the two argmaxes coincide); and whether it did so with an action
      different from `argmax q_long`. Both flags are False on exploring steps and for DQN.
    """
    q_long = _as_float(q_long)
    if q_long.ndim != 1:
        raise ValueError(f"q_long must have shape [A] (one state), got {q_long.shape}.")
    gamma = settings["gamma"]
    if q_short is None:
        q, gammas = q_long[None], (gamma,)
    else:
        q_short = _as_float(q_short)
        if q_short.shape != q_long.shape:
            raise ValueError(
                f"q_short must have the shape of q_long {q_long.shape}, got {q_short.shape}."
            )
        q, gammas = jnp.stack([q_long, q_short]), (gamma, settings["gamma_short"])
    select = make_head_selector(acting="npv", gammas=gammas,
                                probability=make_short_probability(**settings),
                                measure=settings["ambiguity"], tau=settings["tau"])
    action, head, differed = select(key, q, epsilon)
    return action, head > 0, differed


# ---------------------------------------------------------------- N heads

def candidate_head(q_short: jax.Array, short_gammas: Sequence[float], *, measure: str,
                   tau: float) -> jax.Array:
    """Among the short heads `q_short` [K, A] (discounts `short_gammas`, longest first), the
    one whose maximum is least ambiguous (docs/family.md): the argmin of each head's ambiguity,
    ties to the longer horizon. An int32 index into the K short heads."""
    ambiguity_of = ambiguity_function(measure)
    values = jnp.stack([ambiguity_of(q_short[i], gamma=g, tau=tau)
                        for i, g in enumerate(short_gammas)])
    return jnp.argmin(values).astype(jnp.int32)


def hyperbolic_weights(gammas: Sequence[float], *, k: float) -> np.ndarray:
    """Fedus et al. (2019)'s weights of the heads in their hyperbolic Q-value, one per head.

    Their identity 1/(1 + k t) = ∫₀¹ b^(k t) db makes the hyperbolically discounted value the
    integral over b of the value learnt with discount γ = b^k. Their code
    (google-research/hyperbolic_discount, `integrate_q_values`, integral_estimate='lower', the
    default) estimates it by a lower Riemann sum over the heads' points b_i = γ_i^(1/k): the head
    at b_i weighs b_(i+1) − b_i, the largest weighs 1 − b_max. Their heads sit on a grid
    chosen for this (b from 0 up, `compute_eval_gamma_interval`); here the heads are the
    config's discounts, so the points are wherever those put them and the strip [0, b_min),
    where no head was learnt, is left out. Returned in the heads' own order.
    """
    gammas = np.asarray(gammas, dtype=np.float64)
    points = gammas ** (1.0 / k)
    order = np.argsort(points)
    right = np.append(points[order][1:], 1.0)
    weights = np.empty_like(points)
    weights[order] = right - points[order]
    return weights


def candidate(q: jax.Array, gammas: Sequence[float], *, measure: str, tau: float
              ) -> tuple[jax.Array, jax.Array, jax.Array | float]:
    """The candidate short head of q [H, A] (`candidate_head`): (its index among the short
    heads, its values [A], its discount)."""
    if len(gammas) == 2:  # the paper's case, with the discount as a Python number
        return jnp.int32(0), q[1], gammas[1]
    index = candidate_head(q[1:], gammas[1:], measure=measure, tau=tau)
    return index, q[1:][index], jnp.asarray(gammas[1:], jnp.float32)[index]


def perturbed(choice_key: jax.Array, long_action: jax.Array, num_actions: int, *, p: float
              ) -> jax.Array:
    """`long_action`, except with probability `p` one of the other actions, uniformly."""
    if num_actions < 2:
        return long_action
    takes_key, other_key = jax.random.split(choice_key)
    takes = jax.random.bernoulli(takes_key, p)
    # One of the A − 1 other actions, uniformly: draw from 0..A−2, skip argmax Q.
    other = jax.random.randint(other_key, (), 0, num_actions - 1, dtype=jnp.int32)
    other = other + (other >= long_action).astype(jnp.int32)
    return jnp.where(takes, other, long_action)


def epsilon_greedy(key: jax.Array, q: jax.Array, epsilon: jax.Array, *,
                   greedy: Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]
                   ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`make_head_selector`'s `select`: a uniformly random action with probability `epsilon`,
    else `greedy(choice key, q)`'s; the key is split (explore, random action, choice)."""
    q = _as_float(q)
    if q.ndim != 2:
        raise ValueError(f"q must have shape [H, A] (one state), got {q.shape}.")
    explore_key, action_key, choice_key = jax.random.split(key, 3)
    explores = jax.random.uniform(explore_key) < epsilon
    random_action = jax.random.randint(action_key, (), 0, q.shape[1], dtype=jnp.int32)
    greedy_action, head = greedy(choice_key, q)
    action = jnp.where(explores, random_action, greedy_action)
    head = jnp.where(explores, 0, head).astype(jnp.int32)
    differed = ~explores & (greedy_action != jnp.argmax(q[0]))
    return action, head, differed


def make_head_selector(*, acting: str, gammas: Sequence[float],
                       probability: Callable[..., jax.Array] | None = None,
                       measure: str, tau: float, mix_p: float = 0.0,
                       perturb_p: float = 0.0, hyperbolic_k: float = 0.1):
    """`select(key, q [H, A], epsilon) -> (action, head, differed)` over H heads (long first,
    discounts `gammas`), for the acting rule `acting`, chosen once:

    - `npv`: the candidate short head (`candidate_head`) acts with eq. 10's probability
      `probability(q_long, q_candidate, its gamma)` against Q; with one short head exactly
      the paper's rule (`select_action`);
    - `largest`: Q always acts (the short heads learn but never act);
    - `mix`: the candidate acts with the fixed probability `mix_p`, whatever the ambiguity;
    - `hyperbolic`: the argmax of Σᵢ wᵢ Qᵢ (`hyperbolic_weights`);
    - `perturb`: argmax Q, except that with probability `perturb_p` a uniformly random action
      other than argmax Q (so the greedy action changes at exactly that rate; no head acts).

    `head` is the index of the head whose argmax was taken (0: Q, also on exploring steps;
    -1: `hyperbolic`, where the weighted sum acts, no head alone); `differed`: a greedy action
    that is not argmax Q. The key is split (explore, random action, choice) as in
    `select_action`, which is this function for one or two heads.
    """
    if acting not in ACTINGS:
        raise ValueError(f"acting={acting!r}; allowed: {', '.join(ACTINGS)}")
    num_short = len(gammas) - 1
    if acting == "hyperbolic":
        weights = jnp.asarray(hyperbolic_weights(gammas, k=hyperbolic_k), jnp.float32)

    def largest(choice_key, q):
        return jnp.argmax(q[0]).astype(jnp.int32), jnp.int32(0)

    def perturb(choice_key, q):
        long_action = jnp.argmax(q[0]).astype(jnp.int32)
        return perturbed(choice_key, long_action, q.shape[1], p=perturb_p), jnp.int32(0)

    def hyperbolic(choice_key, q):
        return jnp.argmax(jnp.tensordot(weights, q, axes=1)).astype(jnp.int32), jnp.int32(-1)

    def candidate_or_long(choice_key, q):
        """`npv` and `mix`: the candidate short head's argmax, with probability p, else Q's."""
        long_action = jnp.argmax(q[0]).astype(jnp.int32)
        index, q_candidate, candidate_gamma = candidate(q, gammas, measure=measure, tau=tau)
        p = probability(q[0], q_candidate, candidate_gamma) if acting == "npv" else mix_p
        takes = jax.random.bernoulli(choice_key, p)
        action = jnp.where(takes, jnp.argmax(q_candidate).astype(jnp.int32), long_action)
        return action, jnp.where(takes, index + 1, 0).astype(jnp.int32)

    greedy_of = {"npv": candidate_or_long, "largest": largest, "mix": candidate_or_long,
                 "hyperbolic": hyperbolic, "perturb": perturb}
    # (choice key, q [H, A]) -> (greedy action, head); with no short head only Q can act.
    greedy = greedy_of[acting] if acting == "perturb" or num_short > 0 else largest

    return functools.partial(epsilon_greedy, greedy=greedy)


def selector_for(config) -> Callable:
    """The head selector a `Config` names (`make_head_selector` with eq. 10's probability from
    `make_short_probability`), built in one place for every member whose heads are Q-values."""
    probability = make_short_probability(
        k=config.k, rule=config.rule, ambiguity=config.ambiguity, gamma=config.gamma,
        gamma_short=config.gamma_short[0], tau=config.tau)
    return make_head_selector(
        acting=config.acting, gammas=config.gammas, probability=probability,
        measure=config.ambiguity, tau=config.tau, mix_p=config.mix_p,
        perturb_p=config.perturb_p, hyperbolic_k=config.hyperbolic_k)
