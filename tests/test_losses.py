"""Tests of npvdqn.losses: Algorithm 1's target y, its Double DQN variant and the TD losses."""

import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn.core.losses import (
    double_q_learning_target,
    n_step_target,
    q_learning_target,
    td_loss,
    window_end,
)

# ---------------------------------------------------------------- q_learning_target


@pytest.mark.parametrize(
    ("gamma", "expected"),
    [
        (0.99, 5.95),  # 1 + 0.99 * max(2, 5)
        (0.7, 4.5),  # 1 + 0.7 * max(2, 5)
    ],
)
def test_q_learning_target_bootstraps_with_each_gamma(gamma, expected):
    y = q_learning_target(1.0, False, jnp.array([2.0, 5.0]), gamma=gamma)
    np.testing.assert_allclose(y, expected, rtol=1e-6)


def test_q_learning_target_negative_values():
    # -1.5 + 0.99 * max(-4, -2, -3) = -1.5 - 1.98 = -3.48
    y = q_learning_target(-1.5, False, jnp.array([-4.0, -2.0, -3.0]), gamma=0.99)
    np.testing.assert_allclose(y, -3.48, rtol=1e-6)


def test_q_learning_target_terminated_is_reward_exactly():
    for gamma in (0.99, 0.7):
        y = q_learning_target(1.25, True, jnp.array([2.0, 5.0]), gamma=gamma)
        assert float(y) == 1.25
    # Not finite next values do not leak into a terminal target.
    y = q_learning_target(1.25, True, jnp.array([jnp.inf, jnp.nan]), gamma=0.99)
    assert float(y) == 1.25


def test_q_learning_target_accepts_float_terminated():
    # 0/1 floats, as stored in a replay buffer: 1 + 0.99 * 5 and 1
    q_next = jnp.array([2.0, 5.0])
    np.testing.assert_allclose(q_learning_target(1.0, 0.0, q_next, gamma=0.99), 5.95, rtol=1e-6)
    assert float(q_learning_target(1.0, 1.0, q_next, gamma=0.99)) == 1.0


def test_targets_have_no_truncated_argument():
    # Truncation (a time limit) never cuts the bootstrap, so it is not an argument at all.
    for target_fn in (q_learning_target, double_q_learning_target):
        assert "truncated" not in inspect.signature(target_fn).parameters


def test_gamma_is_keyword_only():
    with pytest.raises(TypeError):
        q_learning_target(1.0, False, jnp.array([2.0, 5.0]), 0.99)


def test_q_learning_target_stops_gradient():
    grad = jax.grad(lambda q: q_learning_target(1.0, False, q, gamma=0.99))(jnp.array([2.0, 5.0]))
    np.testing.assert_array_equal(grad, 0.0)


def test_q_learning_target_rejects_batched_q_next():
    with pytest.raises(ValueError, match="one transition"):
        q_learning_target(1.0, False, jnp.zeros((4, 2)), gamma=0.99)


# ---------------------------------------------------------------- double_q_learning_target


def test_double_q_learning_target_literal():
    # online argmax of [3, 1, 0] is 0; target value there is 2: 1 + 0.99 * 2 = 2.98
    # (DQN would use max(2, 5, 1) = 5: 1 + 0.99 * 5 = 5.95)
    q_next_target = jnp.array([2.0, 5.0, 1.0])
    q_next_online = jnp.array([3.0, 1.0, 0.0])
    y = double_q_learning_target(1.0, False, q_next_target, q_next_online, gamma=0.99)
    np.testing.assert_allclose(y, 2.98, rtol=1e-6)
    # gamma 0.7: 1 + 0.7 * 2 = 2.4
    y = double_q_learning_target(1.0, False, q_next_target, q_next_online, gamma=0.7)
    np.testing.assert_allclose(y, 2.4, rtol=1e-6)


def test_double_q_learning_target_tie_goes_to_first_index():
    # online [1, 1, 0] ties: argmax 0; 0 + 0.9 * 4 = 3.6
    y = double_q_learning_target(
        0.0, False, jnp.array([4.0, 8.0, 0.0]), jnp.array([1.0, 1.0, 0.0]), gamma=0.9
    )
    np.testing.assert_allclose(y, 3.6, rtol=1e-6)


def test_double_q_learning_target_terminated_is_reward_exactly():
    y = double_q_learning_target(
        -0.5, True, jnp.array([2.0, 5.0]), jnp.array([3.0, 1.0]), gamma=0.99
    )
    assert float(y) == -0.5


def test_double_q_reduces_to_q_learning_when_networks_agree():
    q_next = jax.random.normal(jax.random.key(0), (5,))
    for terminated in (False, True):
        np.testing.assert_allclose(
            double_q_learning_target(0.3, terminated, q_next, q_next, gamma=0.99),
            q_learning_target(0.3, terminated, q_next, gamma=0.99),
            rtol=1e-6,
        )


def test_double_q_learning_target_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="same shape"):
        double_q_learning_target(1.0, False, jnp.zeros(3), jnp.zeros(4), gamma=0.99)


# ---------------------------------------------------------------- batching and jit


def test_targets_vmap_equal_loop_and_jit():
    r = jnp.array([1.0, -1.0, 0.5, 2.0])
    terminated = jnp.array([False, True, False, False])
    q_next_target = jnp.array([[2.0, 5.0], [1.0, 1.0], [-3.0, -4.0], [0.0, 7.0]])
    q_next_online = jnp.array([[9.0, 0.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
    # q-learning: 1 + 0.99 * 5, -1, 0.5 + 0.99 * -3, 2 + 0.99 * 7
    expected = [5.95, -1.0, -2.47, 8.93]
    batched = jax.vmap(lambda *x: q_learning_target(*x, gamma=0.99))(r, terminated, q_next_target)
    looped = [
        q_learning_target(r[i], terminated[i], q_next_target[i], gamma=0.99) for i in range(4)
    ]
    jitted = jax.jit(jax.vmap(lambda *x: q_learning_target(*x, gamma=0.99)))(
        r, terminated, q_next_target
    )
    np.testing.assert_allclose(batched, expected, rtol=1e-6)
    np.testing.assert_allclose(batched, looped, rtol=1e-6)
    np.testing.assert_allclose(jitted, batched, rtol=1e-6)

    # double: online picks 0, 1, 1, 1: 1 + 0.99 * 2, -1, 0.5 + 0.99 * -4, 2 + 0.99 * 7
    expected = [2.98, -1.0, -3.46, 8.93]
    batched = jax.vmap(lambda *x: double_q_learning_target(*x, gamma=0.99))(
        r, terminated, q_next_target, q_next_online
    )
    looped = [
        double_q_learning_target(
            r[i], terminated[i], q_next_target[i], q_next_online[i], gamma=0.99
        )
        for i in range(4)
    ]
    np.testing.assert_allclose(batched, expected, rtol=1e-6)
    np.testing.assert_allclose(batched, looped, rtol=1e-6)


# ---------------------------------------------------------------- td_loss


@pytest.mark.parametrize(
    ("q_pred", "target", "expected"),
    [
        (1.0, 3.0, 4.0),  # (3 - 1)^2
        (3.0, 1.0, 4.0),  # (1 - 3)^2
        (0.5, 0.5, 0.0),
        (-1.0, 0.5, 2.25),  # 1.5^2
    ],
)
def test_mse_literal(q_pred, target, expected):
    np.testing.assert_allclose(td_loss(jnp.array(q_pred), jnp.array(target)), expected)


@pytest.mark.parametrize(
    ("q_pred", "target", "delta", "expected"),
    [
        (1.0, 1.5, 1.0, 0.125),  # |x| = 0.5 <= 1: 0.5 * 0.5^2
        (1.0, 3.0, 1.0, 1.5),  # |x| = 2 > 1: 0.5 * 1^2 + 1 * (2 - 1)
        (3.0, 1.0, 1.0, 1.5),  # symmetric
        (0.0, 3.0, 2.0, 4.0),  # |x| = 3 > 2: 0.5 * 2^2 + 2 * (3 - 2)
        (0.0, 1.0, 2.0, 0.5),  # |x| = 1 <= 2: 0.5 * 1^2
    ],
)
def test_huber_literal(q_pred, target, delta, expected):
    loss = td_loss(jnp.array(q_pred), jnp.array(target), loss="huber", huber_delta=delta)
    np.testing.assert_allclose(loss, expected, rtol=1e-6)


def test_td_loss_is_elementwise_and_vmap_equals_loop():
    q_pred = jnp.array([1.0, 3.0, 0.0])
    target = jnp.array([3.0, 1.0, 0.5])
    for loss in ("mse", "huber"):
        batched = jax.vmap(lambda p, t, loss=loss: td_loss(p, t, loss=loss))(q_pred, target)
        looped = [td_loss(q_pred[i], target[i], loss=loss) for i in range(3)]
        np.testing.assert_allclose(batched, looped, rtol=1e-6)
        np.testing.assert_allclose(td_loss(q_pred, target, loss=loss), batched, rtol=1e-6)
    # mse: 4, 4, 0.25; huber (delta 1): 1.5, 1.5, 0.125
    np.testing.assert_allclose(td_loss(q_pred, target), [4.0, 4.0, 0.25])
    np.testing.assert_allclose(td_loss(q_pred, target, loss="huber"), [1.5, 1.5, 0.125])


def test_td_loss_rejects_unknown_loss():
    with pytest.raises(ValueError, match="mse.*huber"):
        td_loss(jnp.array(1.0), jnp.array(2.0), loss="l1")


# ---------------------------------------------------------------- n-step targets

V = 10.0  # the bootstrap value at the window's end, in every case below


@pytest.mark.parametrize(
    ("rewards", "terminated", "truncated", "gamma", "expected"),
    [
        # no end inside: 1 + 0.5*2 + 0.25*3 + 0.125*V
        ([1.0, 2.0, 3.0], [0, 0, 0], [0, 0, 0], 0.5, 1 + 1 + 0.75 + 1.25),
        # terminated at step 1: 1 + 0.5*2, no bootstrap, step 2's reward never counts
        ([1.0, 2.0, 3.0], [0, 1, 0], [0, 0, 0], 0.5, 2.0),
        # truncated at step 1: 1 + 0.5*2 + 0.25*V (bootstrap through the time limit)
        ([1.0, 2.0, 3.0], [0, 0, 0], [0, 1, 0], 0.5, 2.0 + 2.5),
        # terminated at step 0: the reward only
        ([4.0, 2.0, 3.0], [1, 0, 0], [0, 0, 0], 0.9, 4.0),
        # each head its own gamma: 1 + 0.9*2 + 0.81*3 + 0.729*V
        ([1.0, 2.0, 3.0], [0, 0, 0], [0, 0, 0], 0.9, 1 + 1.8 + 2.43 + 7.29),
        # a second end after the first changes nothing: ended at 0 by truncation
        ([1.0, 2.0, 3.0], [0, 1, 0], [1, 0, 0], 0.5, 1.0 + 5.0),
    ],
)
def test_n_step_target_by_hand(rewards, terminated, truncated, gamma, expected):
    target = n_step_target(jnp.array(rewards), jnp.array(terminated, bool),
                           jnp.array(truncated, bool), jnp.float32(V), gamma=gamma)
    np.testing.assert_allclose(target, expected, rtol=1e-6)


def test_window_end_is_the_first_end_or_the_last_step():
    assert int(window_end(jnp.array([0, 0, 0], bool), jnp.array([0, 0, 0], bool))) == 2
    assert int(window_end(jnp.array([0, 0, 1], bool), jnp.array([0, 1, 0], bool))) == 1


def test_one_step_target_is_q_learning_target():
    q_next = jnp.array([2.0, 5.0])
    for terminated in (False, True):
        one = n_step_target(jnp.array([1.0]), jnp.array([terminated]), jnp.array([False]),
                            q_next.max(), gamma=0.99)
        assert float(one) == float(q_learning_target(1.0, terminated, q_next, gamma=0.99))
