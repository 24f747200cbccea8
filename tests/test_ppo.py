"""Tests of npvdqn.core.ppo on hand-worked numbers: GAE with a termination and a truncation for two
discounts, the clipped objective, the value loss, the entropy and the selector over policies."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn.core import ppo
from npvdqn.core.selection import make_short_probability

# One environment, 4 steps: step 1 terminates, step 2 is cut by a time limit.
REWARD = jnp.array([1.0, 2.0, 3.0, 4.0])
TERMINATED = jnp.array([False, True, False, False])
TRUNCATED = jnp.array([False, False, True, False])
VALUE = jnp.array([0.5, 1.0, 2.0, 1.5])  # V(s_t)
# V(s'_t) of the true next observations: at step 1 a terminal one (never read), at step 2 the
# final observation before the reset, at step 3 the one after the rollout's end.
NEXT_VALUE = jnp.array([1.0, 9.0, 4.0, 3.0])


@pytest.mark.parametrize("gamma, expected", [
    # γ = 0.9, λ = 0.5: δ = [1 + 0.9·1 − 0.5, 2 − 1, 3 + 0.9·4 − 2, 4 + 0.9·3 − 1.5]
    #                     = [1.4, 1.0, 4.6, 5.2];
    # A₃ = 5.2; A₂ = 4.6 (the trace is cut at the truncation, its δ bootstraps from 4.0);
    # A₁ = 1.0 (termination); A₀ = 1.4 + 0.9·0.5·1.0 = 1.85.
    (0.9, [1.85, 1.0, 4.6, 5.2]),
    # γ = 0.5: δ = [1 + 0.5 − 0.5, 1.0, 3 + 2 − 2, 4 + 1.5 − 1.5] = [1, 1, 3, 4];
    # A₀ = 1 + 0.5·0.5·1 = 1.25.
    (0.5, [1.25, 1.0, 3.0, 4.0]),
])
def test_gae_by_hand_with_a_termination_and_a_truncation(gamma, expected):
    advantages = ppo.gae(REWARD, TERMINATED, TRUNCATED, VALUE, NEXT_VALUE, gamma=gamma,
                         lambda_=0.5)
    np.testing.assert_allclose(advantages, expected, rtol=1e-6)
    jitted = jax.jit(ppo.gae)(REWARD, TERMINATED, TRUNCATED, VALUE,
                                                  NEXT_VALUE, gamma=gamma, lambda_=0.5)
    np.testing.assert_allclose(jitted, expected, rtol=1e-6)


def test_gae_of_two_discounts_vmapped_equals_each_alone():
    both = jax.vmap(lambda g: ppo.gae(REWARD, TERMINATED, TRUNCATED, VALUE, NEXT_VALUE,
                                      gamma=g, lambda_=0.5))(jnp.array([0.9, 0.5]))
    np.testing.assert_allclose(both, [[1.85, 1.0, 4.6, 5.2], [1.25, 1.0, 3.0, 4.0]], rtol=1e-6)


def test_gae_is_finite_when_the_terminal_value_is_not():
    advantages = ppo.gae(REWARD, TERMINATED, TRUNCATED, VALUE, NEXT_VALUE.at[1].set(jnp.nan),
                         gamma=0.9, lambda_=0.5)
    np.testing.assert_allclose(advantages, [1.85, 1.0, 4.6, 5.2], rtol=1e-6)


def test_gae_reduces_to_td_errors_at_lambda_0_and_to_returns_at_lambda_1():
    no_end = jnp.zeros(4, bool)
    zero = jnp.zeros(4)
    # λ = 0: δ_t = r_t + 0.9 V(s'_t) − V(s_t).
    np.testing.assert_allclose(ppo.gae(REWARD, no_end, no_end, VALUE, NEXT_VALUE, gamma=0.9,
                                       lambda_=0.0), REWARD + 0.9 * NEXT_VALUE - VALUE,
                               rtol=1e-6)
    # λ = 1, V = 0 and no end: the discounted returns 1 + 0.9·2 + 0.81·3 + 0.729·4 = 8.146, …
    np.testing.assert_allclose(ppo.gae(REWARD, no_end, no_end, zero, zero, gamma=0.9,
                                       lambda_=1.0), [8.146, 7.94, 6.6, 4.0], rtol=1e-6)


def test_clipped_surrogate_by_hand():
    # ρ = [1.5, 0.5, 1.1], A = [1, 1, −2], ε = 0.2: clip(ρ) = [1.2, 0.8, 1.1];
    # min(ρA, clip(ρ)A) = [min(1.5, 1.2), min(0.5, 0.8), min(−2.2, −2.2)] = [1.2, 0.5, −2.2];
    # loss = −mean = −(−0.5 / 3) = 0.1666…
    old = jnp.array([-1.0, -0.3, -2.0])
    log_prob = old + jnp.log(jnp.array([1.5, 0.5, 1.1]))
    loss = ppo.clipped_surrogate_loss(log_prob, old, jnp.array([1.0, 1.0, -2.0]), clip_eps=0.2)
    np.testing.assert_allclose(loss, 0.5 / 3, rtol=1e-5)


def test_clipped_surrogate_at_ratio_one_is_minus_the_mean_advantage():
    log_prob = jnp.array([-0.5, -1.5])
    loss = ppo.clipped_surrogate_loss(log_prob, log_prob, jnp.array([2.0, -1.0]), clip_eps=0.2)
    np.testing.assert_allclose(loss, -0.5, rtol=1e-6)


def test_clipped_value_loss_by_hand():
    # V = [2, 0], V_old = [1, 1], R = [3, 0.5], ε = 0.2: clipped V = [1.2, 0.8];
    # (V − R)² = [1, 0.25], (clipped − R)² = [3.24, 0.09]; ½ mean max = ½ (3.24 + 0.25) / 2.
    loss = ppo.clipped_value_loss(jnp.array([2.0, 0.0]), jnp.array([1.0, 1.0]),
                                  jnp.array([3.0, 0.5]), clip_eps=0.2)
    np.testing.assert_allclose(loss, 0.8725, rtol=1e-6)


def test_entropy_and_log_prob_by_hand():
    np.testing.assert_allclose(ppo.entropy(jnp.array([[0.0, 0.0], [5.0, 5.0]])),
                               [np.log(2)] * 2, rtol=1e-6)
    # softmax([0, ln 3]) = [1/4, 3/4]
    np.testing.assert_allclose(ppo.log_prob_of(jnp.array([0.0, np.log(3.0)]), jnp.int32(1)),
                               np.log(0.75), rtol=1e-6)


def test_normalized_has_mean_0_and_std_1():
    out = ppo.normalized(jnp.array([1.0, 2.0, 3.0, 6.0]))
    np.testing.assert_allclose([out.mean(), out.std()], [0.0, 1.0], atol=1e-6)


# Two actor heads, 3 actions. Range ambiguity (eq. 11) on log-probabilities, which is that of
# the logits (a shift per state): long (0.9 − 0) / (1 − 0) = 0.9, ambiguous;
# short (0.2 − 0) / (2 − 0) = 0.1, clear. Modes: long 1, short 2.
LOGITS = jnp.array([[0.0, 1.0, 0.9], [0.0, 0.2, 2.0]])
GAMMAS = (0.99, 0.7)


def _probability(rule):
    return make_short_probability(k=2.0, rule=rule, ambiguity="range", gamma=0.99,
                                  gamma_short=0.7, tau=1.0)


def test_selector_probability_on_log_probabilities_by_hand():
    log_p = jax.nn.log_softmax(LOGITS)
    # paper: (r' / (r + r'))² = (0.1 / 1.0)² = 0.01; intent: (r / (r + r'))² = 0.81
    np.testing.assert_allclose(_probability("paper")(log_p[0], log_p[1]), 0.01, rtol=1e-4)
    np.testing.assert_allclose(_probability("intent")(log_p[0], log_p[1]), 0.81, rtol=1e-4)
    # the long policy clearer than the short one: never the short one
    assert float(_probability("intent")(log_p[1], log_p[0])) == 0.0


def test_greedy_selector_takes_the_short_mode_at_the_rate_of_eq_10():
    select = ppo.make_policy_selector(acting="npv", gammas=GAMMAS, greedy=True,
                                      probability=_probability("intent"))
    keys = jax.random.split(jax.random.key(0), 4000)
    action, head, differed = jax.vmap(select, in_axes=(0, None))(keys, LOGITS)
    took = np.asarray(head == 1)
    assert set(np.asarray(action[took]).tolist()) == {2}  # the short mode
    assert set(np.asarray(action[~took]).tolist()) == {1}  # the long mode
    np.testing.assert_array_equal(differed, took)  # the modes differ, so differed = took
    assert abs(took.mean() - 0.81) < 0.02


@pytest.mark.parametrize("mix_p, expected", [(1.0, (2, 1, True)), (0.0, (1, 0, False))])
def test_greedy_mix_selector_by_hand(mix_p, expected):
    select = ppo.make_policy_selector(acting="mix", gammas=GAMMAS, greedy=True, mix_p=mix_p)
    action, head, differed = select(jax.random.key(3), LOGITS)
    assert (int(action), int(head), bool(differed)) == expected


def test_sampling_largest_never_differs_from_the_long_draw():
    select = ppo.make_policy_selector(acting="largest", gammas=GAMMAS[:1], greedy=False)
    keys = jax.random.split(jax.random.key(1), 2000)
    action, head, differed = jax.vmap(select, in_axes=(0, None))(keys, LOGITS[:1])
    assert not bool(differed.any()) and not bool(head.any())
    counts = np.bincount(np.asarray(action), minlength=3) / 2000  # softmax([0, 1, 0.9])
    np.testing.assert_allclose(counts, jax.nn.softmax(LOGITS[0]), atol=0.03)


def test_sampling_mix_differs_only_where_the_short_draw_acted():
    select = ppo.make_policy_selector(acting="mix", gammas=GAMMAS, greedy=False, mix_p=0.5)
    keys = jax.random.split(jax.random.key(2), 2000)
    _, head, differed = jax.vmap(select, in_axes=(0, None))(keys, LOGITS)
    assert not bool((differed & (head == 0)).any())
    assert 0.3 < float(differed.mean()) < 0.5  # P(short draw ≠ long draw) ≈ 0.5 · 0.8


def test_greedy_perturb_always_leaves_the_long_mode_at_p_1():
    select = ppo.make_policy_selector(acting="perturb", gammas=GAMMAS[:1], greedy=True,
                                      perturb_p=1.0)
    keys = jax.random.split(jax.random.key(4), 200)
    action, head, differed = jax.vmap(select, in_axes=(0, None))(keys, LOGITS[:1])
    assert bool(differed.all()) and set(np.asarray(action).tolist()) == {0, 2}
    assert not bool(head.any())


def test_actor_heads_per_acting_rule():
    assert [ppo.num_actor_heads(a, 2) for a in ("npv", "mix", "largest", "perturb")] == [
        2, 2, 1, 1]
