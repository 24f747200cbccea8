"""The replay memory: the ring buffer, n-step windows, and proportional prioritized replay
(sampling frequencies against the priorities by a chi-square test, importance weights by hand)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from npvdqn.core import replay


def filled(capacity: int, count: int, *, prioritized: bool = False) -> replay.ReplayBuffer:
    """A buffer of 1-D observations, transition t has obs t, reward t and next obs t + 1."""
    buffer = replay.init_buffer(capacity, (1,), prioritized=prioritized)
    for t in range(count):
        buffer = replay.add(buffer, replay.Transition(
            jnp.array([t], jnp.float32), jnp.int32(t % 2), jnp.float32(t),
            jnp.array([t + 1], jnp.float32), jnp.bool_(t == 4), jnp.bool_(t == 6)))
    return buffer


def test_the_ring_overwrites_the_oldest():
    buffer = filled(5, 7)  # slots hold t = 5, 6, 2, 3, 4
    np.testing.assert_array_equal(buffer.data.reward, [5, 6, 2, 3, 4])
    assert (int(buffer.position), int(buffer.size)) == (2, 5)


def test_windows_start_only_where_n_steps_follow():
    buffer = filled(5, 7)  # newest t = 6 (slot 1), then 5 (slot 0), 4, 3, 2 (slots 4, 3, 2)
    # n = 3: the two newest (t = 6, 5) cannot start a window yet.
    np.testing.assert_array_equal(replay.startable(buffer, 3), [False, False, True, True, True])
    starts = replay.sample_uniform_starts(buffer, jax.random.key(0), 2000, 3)
    assert set(np.asarray(starts).tolist()) == {2, 3, 4}
    # A window from t = 3 (slot 3) runs t = 3, 4, 5 across the ring's end.
    window = replay.gather_windows(buffer, jnp.array([3]), 3)
    np.testing.assert_array_equal(window.reward, [[3, 4, 5]])
    np.testing.assert_array_equal(window.terminated, [[False, True, False]])
    np.testing.assert_array_equal(window.next_obs[..., 0], [[4, 5, 6]])
    assert int(window.obs[0, 0]) == 3 and int(window.action[0]) == 1


def test_new_transitions_get_the_largest_priority_so_far():
    buffer = filled(8, 3, prioritized=True)
    np.testing.assert_array_equal(buffer.priority[:3], [1.0, 1.0, 1.0])
    buffer = replay.update_priorities(buffer, jnp.array([0, 1]), jnp.array([3.0, 0.0]),
                                      alpha=1.0)
    # p = (|δ| + 1e-6)^α: 3.000001 and 1e-6; the largest seen is now 3.000001.
    np.testing.assert_allclose(buffer.priority[:3], [3.000001, 1e-6, 1.0], rtol=1e-6)
    buffer = replay.add(buffer, replay.Transition(jnp.zeros(1), jnp.int32(0), jnp.float32(0),
                                                  jnp.zeros(1), jnp.bool_(False),
                                                  jnp.bool_(False)))
    np.testing.assert_allclose(buffer.priority[3], 3.000001, rtol=1e-6)


def test_prioritized_sampling_frequencies_follow_the_priorities():
    buffer = filled(6, 6, prioritized=True)
    priority = jnp.array([1.0, 2.0, 3.0, 4.0, 0.5, 1.5])
    buffer = buffer.replace(priority=priority)
    draws = 60_000
    index, _ = replay.sample_prioritized(buffer, jax.random.key(1), draws, 1, jnp.float32(1.0))
    observed = np.bincount(np.asarray(index), minlength=6)
    expected = draws * np.asarray(priority) / float(priority.sum())
    _, p_value = stats.chisquare(observed, expected)
    assert p_value > 0.01, (observed, expected, p_value)


def test_importance_weights_by_hand():
    """Priorities 1, 2, 1 (total 4, N = 3): P = 1/4, 1/2, 1/4, so (N P)^-β = (4/3)^β for slots
    0 and 2 and (2/3)^β for slot 1; divided by the batch's largest (a slot 0 or 2 is drawn):
    1 for slots 0 and 2 and (1/2)^β for slot 1 — 0.5 with β = 1, 0.5^0.5 with β = 0.5."""
    buffer = filled(3, 3, prioritized=True).replace(priority=jnp.array([1.0, 2.0, 1.0]))
    for beta, slot_1 in ((1.0, 0.5), (0.5, 0.5 ** 0.5)):
        index, weights = replay.sample_prioritized(buffer, jax.random.key(2), 500, 1,
                                                   jnp.float32(beta))
        assert set(np.asarray(index).tolist()) == {0, 1, 2}
        expected = np.where(np.asarray(index) == 1, slot_1, 1.0)
        np.testing.assert_allclose(weights, expected, rtol=1e-6)


def test_importance_weights_are_relative_to_the_batch():
    """A batch drawn only from slot 1 (P = 1/2): its largest weight is its own, so all are 1."""
    buffer = filled(3, 3, prioritized=True).replace(priority=jnp.array([0.0, 1.0, 0.0]))
    _, weights = replay.sample_prioritized(buffer, jax.random.key(4), 50, 1, jnp.float32(1.0))
    np.testing.assert_array_equal(weights, np.ones(50, np.float32))


def test_prioritized_windows_never_start_at_the_newest():
    buffer = filled(5, 7, prioritized=True)
    index, _ = replay.sample_prioritized(buffer, jax.random.key(3), 3000, 3, jnp.float32(0.4))
    assert set(np.asarray(index).tolist()) == {2, 3, 4}
