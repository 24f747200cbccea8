"""Tests of npvdqn.selection: eq. 11's ratio, the gap measure, eq. 10's P and the selector."""

import inspect
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from npvdqn.config import Config
from npvdqn.core.selection import (
    ShortProbabilitySettings,
    ambiguity,
    candidate_head,
    gap_ambiguity,
    hyperbolic_weights,
    make_head_selector,
    make_short_probability,
    ratio,
    select_action,
    short_probability,
)

RULES = ("paper", "intent")
MEASURES = ("range", "gap")
# The paper's settings (Config's defaults), given explicitly: the selector has no defaults
# of its own for them.
PAPER = {"k": 2.0, "rule": "paper", "ambiguity": "range", "gamma": 0.99, "gamma_short": 0.7,
         "tau": 1.0}
STATIC = ("rule", "ambiguity", "gamma", "gamma_short", "tau")


def paper(**overrides):
    return {**PAPER, **overrides}


# ---------------------------------------------------------------- ratio (eq. 11)


@pytest.mark.parametrize(
    ("q", "expected"),
    [
        ([1.0, 2.0, 3.0], 0.5),  # (2 - 1) / (3 - 1)
        ([3.0, 3.0, 1.0], 1.0),  # tie at the top: second == max
        ([5.0, 5.0, 5.0], 1.0),  # all equal: 0/0 decided as 1
        ([0.0, -1.0, 10.0, 4.0], 5.0 / 11.0),  # (4 - (-1)) / (10 - (-1))
        ([1.0, 3.0], 0.0),  # two actions: second == min
        ([3.0, 1.0], 0.0),
        ([2.0, 2.0], 1.0),  # two equal actions
        ([7.0], 1.0),  # one action: defined as 1
        ([4.0, 1.0, 1.0], 0.0),  # (1 - 1) / (4 - 1): a clear maximum
    ],
)
def test_ratio_literal(q, expected):
    np.testing.assert_allclose(ratio(jnp.array(q)), expected, rtol=1e-6)


def test_ratio_of_integers_is_float():
    # (2 - 1) / (3 - 1), not integer division
    np.testing.assert_allclose(ratio(jnp.array([1, 2, 3])), 0.5)


def test_ratio_all_equal_has_no_nan():
    q = jnp.zeros((4, 3))
    np.testing.assert_array_equal(ratio(q), jnp.ones(4))


def test_ratio_batched_equals_loop():
    q = jnp.array([[1.0, 2.0, 3.0], [3.0, 3.0, 1.0]])  # -> [0.5, 1.0]
    batched = ratio(q)
    looped = jnp.stack([ratio(row) for row in q])
    np.testing.assert_allclose(batched, [0.5, 1.0], rtol=1e-6)
    np.testing.assert_allclose(batched, looped, rtol=1e-6)


def test_ratio_deep_batch_equals_loop():
    q = jax.random.normal(jax.random.key(0), (2, 5, 4))
    looped = np.array([[ratio(q[i, j]) for j in range(5)] for i in range(2)])
    np.testing.assert_allclose(ratio(q), looped, rtol=1e-6)


def test_ratio_jit_equals_no_jit():
    q = jnp.array([[1.0, 2.0, 3.0], [3.0, 3.0, 1.0], [5.0, 5.0, 5.0], [0.0, -1.0, 10.0]])
    np.testing.assert_allclose(jax.jit(ratio)(q), ratio(q), rtol=1e-6)


def test_ratio_rejects_empty_action_axis():
    with pytest.raises(ValueError, match="action"):
        ratio(jnp.zeros((3, 0)))


# ---------------------------------------------------------------- gap measure


def test_gap_ambiguity_literal():
    # exp(-(1 - 0.99) * (1.1 - 1.0) / 1) = exp(-0.001) = 0.9990004998...
    np.testing.assert_allclose(
        gap_ambiguity(jnp.array([1.0, 1.1]), gamma=0.99, tau=1.0), 0.999000499833375, rtol=1e-6
    )
    # exp(-(1 - 0.7) * (1 - 0) / 1) = exp(-0.3) = 0.7408182206...
    np.testing.assert_allclose(
        gap_ambiguity(jnp.array([0.0, 1.0]), gamma=0.7, tau=1.0), 0.7408182206817179, rtol=1e-6
    )
    # exp(-(1 - 0.7) * (4 - 1) / 2) = exp(-0.45) = 0.6376281516...
    np.testing.assert_allclose(
        gap_ambiguity(jnp.array([0.0, 1.0, 4.0]), gamma=0.7, tau=2.0), math.exp(-0.45), rtol=1e-6
    )


def test_gap_ambiguity_is_one_at_a_tie_and_for_one_action():
    np.testing.assert_allclose(gap_ambiguity(jnp.array([3.0, 3.0, 1.0]), gamma=0.99, tau=1.0), 1.0)
    np.testing.assert_allclose(gap_ambiguity(jnp.array([2.0, 2.0, 2.0]), gamma=0.99, tau=1.0), 1.0)
    np.testing.assert_allclose(gap_ambiguity(jnp.array([2.0]), gamma=0.99, tau=1.0), 1.0)


def test_ambiguity_dispatches():
    q = jnp.array([0.0, 1.0, 4.0])
    np.testing.assert_allclose(ambiguity(q, gamma=0.7, measure="range", tau=1.0), ratio(q))
    # (1 - 0) / (4 - 0)
    np.testing.assert_allclose(ambiguity(q, gamma=0.7, measure="range", tau=1.0), 0.25)
    np.testing.assert_allclose(
        ambiguity(q, gamma=0.7, measure="gap", tau=2.0), gap_ambiguity(q, gamma=0.7, tau=2.0)
    )


def test_ambiguity_rejects_unknown_measure():
    with pytest.raises(ValueError, match="range.*gap"):
        ambiguity(jnp.array([1.0, 2.0]), gamma=0.99, measure="entropy", tau=1.0)


# ---------------------------------------------------------------- P (eq. 10)

Q_LONG_HALF = [1.0, 2.0, 3.0]  # ratio 0.5


@pytest.mark.parametrize(
    ("q_long", "q_short", "rule", "expected"),
    [
        # r = 0.5, r' = (0 - 0) / (4 - 0) = 0: paper (0 / 0.5)^2 = 0, intent (0.5 / 0.5)^2 = 1
        (Q_LONG_HALF, [0.0, 0.0, 4.0], "paper", 0.0),
        (Q_LONG_HALF, [0.0, 0.0, 4.0], "intent", 1.0),
        # r = 0.5, r' = (1 - 0) / (4 - 0) = 0.25: paper (0.25 / 0.75)^2 = 1/9,
        # intent (0.5 / 0.75)^2 = 4/9
        (Q_LONG_HALF, [0.0, 1.0, 4.0], "paper", 1.0 / 9.0),
        (Q_LONG_HALF, [0.0, 1.0, 4.0], "intent", 4.0 / 9.0),
        # r' = (3 - 0) / (4 - 0) = 0.75 >= r = 0.5: Q' is not clearer, P = 0
        (Q_LONG_HALF, [0.0, 3.0, 4.0], "paper", 0.0),
        (Q_LONG_HALF, [0.0, 3.0, 4.0], "intent", 0.0),
        # r' = r = 0.5 (same vector): not strictly clearer, P = 0
        (Q_LONG_HALF, Q_LONG_HALF, "paper", 0.0),
        (Q_LONG_HALF, Q_LONG_HALF, "intent", 0.0),
        # all-equal Q: r = 1; r' = 0.25: paper (0.25 / 1.25)^2 = 0.04, intent (1 / 1.25)^2 = 0.64
        ([2.0, 2.0, 2.0], [0.0, 1.0, 4.0], "paper", 0.04),
        ([2.0, 2.0, 2.0], [0.0, 1.0, 4.0], "intent", 0.64),
        # all-equal Q, r' = 0: paper 0, intent (1 / 1)^2 = 1
        ([2.0, 2.0, 2.0], [0.0, 0.0, 4.0], "paper", 0.0),
        ([2.0, 2.0, 2.0], [0.0, 0.0, 4.0], "intent", 1.0),
        # both all-equal: r = r' = 1, P = 0 (and no NaN)
        ([2.0, 2.0, 2.0], [5.0, 5.0, 5.0], "paper", 0.0),
        ([2.0, 2.0, 2.0], [5.0, 5.0, 5.0], "intent", 0.0),
    ],
)
def test_short_probability_literal(q_long, q_short, rule, expected):
    p = short_probability(jnp.array(q_long), jnp.array(q_short), **paper(rule=rule))
    np.testing.assert_allclose(p, expected, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(("rule", "expected"), [("paper", 1.0 / 3.0), ("intent", 2.0 / 3.0)])
def test_short_probability_k_one(rule, expected):
    # r = 0.5, r' = 0.25: paper 0.25 / 0.75 = 1/3, intent 0.5 / 0.75 = 2/3
    p = short_probability(jnp.array(Q_LONG_HALF), jnp.array([0.0, 1.0, 4.0]),
                          **paper(k=1.0, rule=rule))
    np.testing.assert_allclose(p, expected, rtol=1e-6)


def test_paper_rule_equals_eq_10_as_printed():
    # (1 - r / (r + r'))^k with r = 0.5, r' = 0.25, k = 3: (1 - 0.5 / 0.75)^3 = 1/27
    p = short_probability(jnp.array(Q_LONG_HALF), jnp.array([0.0, 1.0, 4.0]), **paper(k=3.0))
    np.testing.assert_allclose(p, (1.0 - 0.5 / 0.75) ** 3, rtol=1e-6)


@pytest.mark.parametrize(
    ("rule", "expected"),
    [
        # r = exp(-0.01 * 0.1) = 0.9990004998, r' = exp(-0.3 * 1) = 0.7408182207,
        # r + r' = 1.7398187205; paper (0.7408182207 / 1.7398187205)^2 = 0.4258019597^2
        # = 0.1813073089; intent (0.9990004998 / 1.7398187205)^2 = 0.5741980403^2 = 0.3297033895
        ("paper", 0.18130730886656526),
        ("intent", 0.32970338950835726),
    ],
)
def test_gap_measure_gives_two_actions_a_chance(rule, expected):
    p = short_probability(
        jnp.array([1.0, 1.1]),
        jnp.array([0.0, 1.0]),
        k=2.0,
        rule=rule,
        ambiguity="gap",
        gamma=0.99,
        gamma_short=0.7,
        tau=1.0,
    )
    np.testing.assert_allclose(p, expected, rtol=1e-5)


two_action_values = st.lists(
    st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=32), min_size=2, max_size=2
)


@settings(max_examples=200, deadline=None)
@given(q_long=two_action_values, q_short=two_action_values)
def test_range_measure_never_picks_short_with_two_actions(q_long, q_short):
    # With two actions ratio is 0 (values differ) or 1 (equal), so r' < r only when Q ties
    # exactly and Q' does not (r = 1, r' = 0): paper (0 / 1)^k = 0, intent (1 / 1)^k = 1.
    # Otherwise P = 0 for both rules.
    q_long, q_short = jnp.array(q_long), jnp.array(q_short)
    p_paper = short_probability(q_long, q_short, **PAPER)
    assert float(p_paper) == 0.0
    p_intent = short_probability(q_long, q_short, **paper(rule="intent"))
    long_tied = q_long[0] == q_long[1]
    short_tied = q_short[0] == q_short[1]
    expected_intent = 1.0 if (long_tied and not short_tied) else 0.0
    assert float(p_intent) == expected_intent


@settings(max_examples=100, deadline=None)
@given(q_long=two_action_values, q_short=two_action_values)
def test_gap_measure_probability_is_finite_and_bounded(q_long, q_short):
    for rule in RULES:
        p = float(
            short_probability(jnp.array(q_long), jnp.array(q_short),
                              **paper(rule=rule, ambiguity="gap"))
        )
        assert 0.0 <= p <= 1.0


def test_range_measure_two_distinct_actions_is_dqn():
    # docs/decisions.md: with two actions and distinct values, both ratios are 0, so r' < r
    # never holds and P = 0 for both rules.
    for rule in RULES:
        p = short_probability(jnp.array([0.3, 0.2]), jnp.array([-5.0, 9.0]), **paper(rule=rule))
        assert float(p) == 0.0


def test_short_probability_batched_equals_loop():
    q_long = jnp.array([[1.0, 2.0, 3.0], [2.0, 2.0, 2.0], [1.0, 2.0, 3.0]])
    q_short = jnp.array([[0.0, 1.0, 4.0], [0.0, 1.0, 4.0], [0.0, 3.0, 4.0]])
    for measure in MEASURES:
        for rule in RULES:
            batched = short_probability(q_long, q_short, **paper(rule=rule, ambiguity=measure))
            looped = jnp.stack(
                [
                    short_probability(ql, qs, **paper(rule=rule, ambiguity=measure))
                    for ql, qs in zip(q_long, q_short, strict=True)
                ]
            )
            np.testing.assert_allclose(batched, looped, rtol=1e-6)
    # paper: [1/9, 0.04, 0]
    np.testing.assert_allclose(
        short_probability(q_long, q_short, **PAPER), [1.0 / 9.0, 0.04, 0.0], rtol=1e-6, atol=1e-7
    )


def test_short_probability_jit_equals_no_jit_with_traced_k():
    q_long = jax.random.normal(jax.random.key(1), (64, 4))
    q_short = 3.0 * jax.random.normal(jax.random.key(2), (64, 4))
    jitted = jax.jit(short_probability, static_argnames=STATIC)
    for measure in MEASURES:
        for rule in RULES:
            for k in (1.0, 2.0):
                np.testing.assert_allclose(
                    jitted(q_long, q_short,
                           **paper(k=jnp.float32(k), rule=rule, ambiguity=measure)),
                    short_probability(q_long, q_short,
                                      **paper(k=k, rule=rule, ambiguity=measure)),
                    rtol=1e-6,
                )


def test_short_probability_has_no_nan_on_equal_values():
    equal = jnp.full((3, 4), 2.0)
    for measure in MEASURES:
        for rule in RULES:
            for q_long, q_short in [(equal, equal), (equal, -equal), (jnp.zeros((3, 1)),) * 2]:
                p = short_probability(q_long, q_short, **paper(rule=rule, ambiguity=measure))
                assert not np.any(np.isnan(p))
                np.testing.assert_array_equal(p, 0.0)


def test_short_probability_rejects_unknown_rule():
    with pytest.raises(ValueError, match="paper.*intent"):
        short_probability(jnp.array([1.0, 2.0]), jnp.array([1.0, 2.0]), **paper(rule="inverse"))


# ---------------------------------------------------------------- select_action


def _select_many(num_keys, q_long, q_short, epsilon, **kwargs):
    keys = jax.random.split(jax.random.key(42), num_keys)
    q_long = jnp.array(q_long)
    q_short = None if q_short is None else jnp.array(q_short)
    select = jax.vmap(lambda key: select_action(key, q_long, q_short, epsilon, **paper(**kwargs)))
    return jax.jit(select)(keys)


def test_epsilon_one_is_uniform():
    actions, took_short, differed = _select_many(
        20_000, [0.0, 1.0, 5.0, 2.0], [9.0, 0.0, 0.0, 0.0], 1.0, rule="intent"
    )
    frequencies = np.bincount(np.asarray(actions), minlength=4) / 20_000
    np.testing.assert_allclose(frequencies, 0.25, atol=0.02)
    assert not np.any(took_short)
    assert not np.any(differed)


def test_epsilon_zero_and_p_zero_is_greedy_on_q_long():
    # paper rule, r = 0.5, r' = 0: P = 0
    actions, took_short, differed = _select_many(1_000, Q_LONG_HALF, [9.0, 0.0, 0.0], 0.0)
    np.testing.assert_array_equal(actions, 2)
    assert not np.any(took_short)
    assert not np.any(differed)


def test_p_one_always_takes_argmax_q_short():
    # intent rule, Q all equal (r = 1, argmax 0 by first index), r' = 0: P = (1 / 1)^2 = 1
    actions, took_short, differed = _select_many(
        1_000, [2.0, 2.0, 2.0], [0.0, 0.0, 4.0], 0.0, rule="intent"
    )
    np.testing.assert_array_equal(actions, 2)
    assert np.all(took_short)
    assert np.all(differed)


def test_took_short_but_same_action_did_not_differ():
    # intent rule, Q = [3, 3, 1] (r = 1, argmax 0), Q' = [4, 0, 0] (r' = 0, argmax 0): P = 1
    actions, took_short, differed = _select_many(
        1_000, [3.0, 3.0, 1.0], [4.0, 0.0, 0.0], 0.0, rule="intent"
    )
    np.testing.assert_array_equal(actions, 0)
    assert np.all(took_short)
    assert not np.any(differed)


@pytest.mark.parametrize(("rule", "p"), [("paper", 1.0 / 9.0), ("intent", 4.0 / 9.0)])
def test_took_short_frequency_matches_p(rule, p):
    # r = 0.5 (argmax 2), r' = 0.25 (argmax 0): P = 1/9 (paper) or 4/9 (intent)
    actions, took_short, differed = _select_many(
        20_000, Q_LONG_HALF, [4.0, 1.0, 0.0], 0.0, rule=rule
    )
    assert abs(float(np.mean(took_short)) - p) < 0.01
    np.testing.assert_array_equal(actions, np.where(took_short, 0, 2))
    np.testing.assert_array_equal(differed, took_short)


def test_exploration_and_short_choice_combine():
    # epsilon = 0.5, intent P = 4/9: took_short only on greedy steps, so about 0.5 * 4/9 = 2/9
    _, took_short, _ = _select_many(20_000, Q_LONG_HALF, [4.0, 1.0, 0.0], 0.5, rule="intent")
    assert abs(float(np.mean(took_short)) - 2.0 / 9.0) < 0.01


def test_no_short_network_is_epsilon_greedy():
    actions, took_short, differed = _select_many(1_000, [0.0, 3.0, 1.0], None, 0.0)
    np.testing.assert_array_equal(actions, 1)
    assert not np.any(took_short)
    assert not np.any(differed)
    # epsilon = 0.5 over 3 actions: a non-greedy action with probability 0.5 * 2/3 = 1/3
    actions, _, _ = _select_many(20_000, [0.0, 3.0, 1.0], None, 0.5)
    assert abs(float(np.mean(actions != 1)) - 1.0 / 3.0) < 0.015


def test_dqn_is_npvdqn_when_p_is_zero():
    # Same key, P = 0 (two distinct-valued actions under "range"): identical actions to DQN.
    keys = jax.random.split(jax.random.key(7), 500)
    q_long, q_short = jnp.array([0.2, 0.1]), jnp.array([-3.0, 4.0])
    npv = jax.vmap(lambda key: select_action(key, q_long, q_short, 0.3, **PAPER)[0])(keys)
    dqn = jax.vmap(lambda key: select_action(key, q_long, None, 0.3, **PAPER)[0])(keys)
    np.testing.assert_array_equal(npv, dqn)


def test_select_action_jit_equals_no_jit_with_traced_k_and_epsilon():
    key = jax.random.key(3)
    q_long, q_short = jnp.array(Q_LONG_HALF), jnp.array([4.0, 1.0, 0.0])
    jitted = jax.jit(select_action, static_argnames=STATIC)
    for sub_key in jax.random.split(key, 20):
        for measure in MEASURES:
            expected = select_action(
                sub_key, q_long, q_short, 0.2, **paper(k=1.0, rule="intent", ambiguity=measure)
            )
            got = jitted(
                sub_key,
                q_long,
                q_short,
                jnp.float32(0.2),
                **paper(k=jnp.float32(1.0), rule="intent", ambiguity=measure),
            )
            for e, g in zip(expected, got, strict=True):
                np.testing.assert_array_equal(e, g)


def test_select_action_dtypes_and_shapes():
    action, took_short, differed = select_action(
        jax.random.key(0), jnp.array(Q_LONG_HALF), jnp.array([4.0, 1.0, 0.0]), 0.1, **PAPER
    )
    assert action.dtype == jnp.int32 and action.shape == ()
    assert took_short.dtype == jnp.bool_ and took_short.shape == ()
    assert differed.dtype == jnp.bool_ and differed.shape == ()
    action, took_short, _ = select_action(jax.random.key(0), jnp.array(Q_LONG_HALF), None, 0.1,
                                      **PAPER)
    assert action.dtype == jnp.int32 and took_short.dtype == jnp.bool_


def test_select_action_rejects_batched_or_mismatched_input():
    with pytest.raises(ValueError, match="one state"):
        select_action(jax.random.key(0), jnp.zeros((2, 3)), None, 0.1, **PAPER)
    with pytest.raises(ValueError, match="shape"):
        select_action(jax.random.key(0), jnp.zeros(3), jnp.zeros(4), 0.1, **PAPER)


# ---------------------------------------------------------------- N heads

def test_candidate_is_the_least_ambiguous_short_head():
    q_short = jnp.array([[1.0, 2.0, 3.0],    # ratio (2-1)/(3-1) = 0.5
                         [0.0, 1.0, 4.0],    # ratio 1/4 = 0.25: the candidate
                         [4.0, 4.0, 1.0]])   # a tie at the top: 1
    assert int(candidate_head(q_short, (0.9, 0.8, 0.7), measure="range", tau=1.0)) == 1
    # Ties go to the longer horizon (the first).
    assert int(candidate_head(q_short[jnp.array([1, 1])], (0.9, 0.7), measure="range",
                              tau=1.0)) == 0


def test_hyperbolic_weights_by_hand():
    """k = 0.1: b = γ^(1/k) = 0.99^10 = 0.904382 and 0.7^10 = 0.0282475; the lower Riemann
    sum gives the head at b its width to the next point: 0.7 gets 0.904382 - 0.0282475 =
    0.876135, 0.99 gets 1 - 0.904382 = 0.095618 (in the heads' order: 0.99 first)."""
    np.testing.assert_allclose(hyperbolic_weights((0.99, 0.7), k=0.1), [0.095618, 0.876135],
                               rtol=1e-5)
    # k = 1: b = γ, so the widths are 1 - 0.9 and 0.9 - 0.5 and 0.5 - 0.2.
    np.testing.assert_allclose(hyperbolic_weights((0.9, 0.5, 0.2), k=1.0), [0.1, 0.4, 0.3])


Q3 = jnp.array([[1.0, 3.0, 0.0],   # Q: argmax 1, ratio (1-0)/(3-0) = 1/3
                [5.0, 0.0, 1.0],   # short 1: argmax 0, ratio 1/5 = 0.2
                [0.0, 0.0, 9.0]])  # short 2: argmax 2, ratio 0: the candidate


def _select(acting, q, epsilon=0.0, **options):
    select = make_head_selector(acting=acting, gammas=(0.99, 0.9, 0.7),
                                probability=make_short_probability(
                                    **paper(rule="intent", k=1.0)),
                                measure="range", tau=1.0, **options)
    keys = jax.random.split(jax.random.key(0), 400)
    return jax.vmap(select, in_axes=(0, None, None))(keys, q, epsilon)


def test_npv_on_three_heads_takes_the_candidate_with_eq_10s_probability():
    """intent rule, k = 1: P = r / (r + r') = (1/3) / (1/3 + 0) = 1: the candidate always acts."""
    action, head, differed = _select("npv", Q3)
    assert (np.asarray(action) == 2).all() and (np.asarray(head) == 2).all()
    assert np.asarray(differed).all()


def test_largest_never_lets_a_short_head_act():
    action, head, differed = _select("largest", Q3)
    assert (np.asarray(action) == 1).all() and (np.asarray(head) == 0).all()
    assert not np.asarray(differed).any()


def test_mix_takes_the_candidate_at_the_fixed_rate():
    _, head, _ = _select("mix", Q3, mix_p=0.25)
    rate = float((np.asarray(head) == 2).mean())
    assert 0.19 < rate < 0.31 and set(np.asarray(head).tolist()) <= {0, 2}


def test_hyperbolic_acts_on_the_weighted_sum():
    """k = 1: weights 0.99 -> 0.01, 0.9 -> 0.09, 0.7 -> 0.2; the sum over actions is
    (0.46, 0.03, 1.89): action 2, no single head."""
    action, head, _ = _select("hyperbolic", Q3, hyperbolic_k=1.0)
    assert (np.asarray(action) == 2).all() and (np.asarray(head) == -1).all()


def test_exploring_steps_are_credited_to_no_short_head():
    _, head, differed = _select("npv", Q3, epsilon=1.0)
    assert (np.asarray(head) == 0).all() and not np.asarray(differed).any()


def test_two_heads_take_q_primes_action_at_eq_10s_hand_worked_rate():
    """Q = (1.0, 1.1, 0.5), Q' = (0.0, 1.0, 4.0); intent rule, k = 0.5, gap ambiguity, τ = 1.
    r = exp(−(1 − 0.99) · (1.1 − 1.0)) = exp(−0.001) = 0.99900; r' = exp(−(1 − 0.7) · (4 − 1))
    = exp(−0.9) = 0.40657; r' < r, so P = (r / (r + r'))^0.5 = (0.99900 / 1.40557)^0.5 = 0.84306.
    Greedy: Q' acts (action 2, head 1, differs from argmax Q = 1) with probability 0.843, else Q
    (action 1); 2,000 draws put the rate within 0.843 ± 0.03 (3.7 standard errors of 0.0081)."""
    q = jnp.array([[1.0, 1.1, 0.5], [0.0, 1.0, 4.0]])
    settings = paper(rule="intent", k=0.5, ambiguity="gap")
    select = make_head_selector(acting="npv", gammas=(0.99, 0.7),
                                probability=make_short_probability(**settings),
                                measure="gap", tau=1.0)
    keys = jax.random.split(jax.random.key(0), 2_000)
    action, head, differed = (np.asarray(x) for x in
                              jax.vmap(select, in_axes=(0, None, None))(keys, q, 0.0))
    assert set(action.tolist()) == {1, 2}
    assert ((action == 2) == (head == 1)).all() and ((action == 2) == differed).all()
    assert abs(float((head == 1).mean()) - 0.84306) < 0.03
    assert float(short_probability(q[0], q[1], **settings)) == pytest.approx(0.84306, abs=1e-4)
    # ε = 1: every step explores, no head acts, nothing differs.
    _, head, differed = jax.vmap(select, in_axes=(0, None, None))(keys, q, 1.0)
    assert (np.asarray(head) == 0).all() and not np.asarray(differed).any()


def test_perturb_at_zero_is_largest():
    assert all((np.asarray(a) == np.asarray(b)).all()
               for a, b in zip(_select("perturb", Q3, perturb_p=0.0), _select("largest", Q3),
                               strict=True))


def test_perturb_at_one_takes_each_other_action_equally_often():
    """argmax Q is action 1: with p = 1 every greedy step takes 0 or 2, each about half the
    time, and is counted as differing; no short head acted."""
    action, head, differed = _select("perturb", Q3, perturb_p=1.0)
    counts = np.bincount(np.asarray(action), minlength=3) / 400
    assert counts[1] == 0 and 0.42 < counts[0] < 0.58 and 0.42 < counts[2] < 0.58
    assert np.asarray(differed).all() and (np.asarray(head) == 0).all()


def test_perturb_differs_at_its_rate():
    _, _, differed = _select("perturb", Q3, perturb_p=0.25)
    assert 0.19 < float(np.asarray(differed).mean()) < 0.31


def test_a_misspelt_acting_rule_is_refused():
    with pytest.raises(ValueError, match="acting='mixx'; allowed: npv, largest"):
        make_head_selector(acting="mixx", gammas=(0.99, 0.7), measure="range", tau=1.0)


def test_the_papers_settings_are_required_keywords_their_defaults_only_in_config():
    for fn in (gap_ambiguity, ambiguity, make_short_probability, candidate_head,
               make_head_selector):
        for name, parameter in inspect.signature(fn).parameters.items():
            if name in (*PAPER, "measure"):
                assert parameter.default is inspect.Parameter.empty, (fn.__name__, name)
                assert parameter.kind is inspect.Parameter.KEYWORD_ONLY, (fn.__name__, name)
    # short_probability and select_action take make_short_probability's keywords, all required.
    assert ShortProbabilitySettings.__required_keys__ == set(PAPER) == set(
        inspect.signature(make_short_probability).parameters)
    for fn in (short_probability, select_action):
        assert inspect.signature(fn).parameters["settings"].kind is inspect.Parameter.VAR_KEYWORD
    without_tau = {name: value for name, value in PAPER.items() if name != "tau"}
    with pytest.raises(TypeError, match="tau"):
        short_probability(jnp.zeros(2), jnp.zeros(2), **without_tau)
    config = Config()
    assert (config.k, config.rule, config.ambiguity, config.gamma, config.gamma_short[0],
            config.tau) == tuple(PAPER.values())
