"""The replay memory: the ring buffer, n-step windows, and proportional prioritized replay
(sampling frequencies against the priorities by a chi-square test, importance weights by hand)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from npvdqn.config import PRIORITIES, Config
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


def test_a_draw_never_lands_on_a_slot_without_mass():
    """float32 cumulative sums round: an entry can be above the one before it although its
    slot has no mass (a gap), and the last can be below the total the draws scale to. A draw in
    such a gap goes to the nearest slot before it with mass; a draw on a slot with mass keeps
    its slot. Literals: mass 1, 0, 2, 0 with a gap of 2^-23 after slot 0 and a total of 3.5."""
    mass = jnp.array([1.0, 0.0, 2.0, 0.0], jnp.float32)
    gap = 1.0 + 2.0 ** -23  # the float32 after 1.0
    cumulative = jnp.array([1.0, gap, 3.0, 3.0], jnp.float32)
    draws = jnp.array([0.5, 1.0, gap - 2.0 ** -24, 2.0, 3.2, 0.0], jnp.float32)
    # 0.5 -> 0; 1.0 is in slot 1's gap (1 <= d < gap) -> 0; 2.0 -> 2; 3.2 is past every sum
    # (the last slot, 3, has no mass) -> 2; 0.0 -> 0
    np.testing.assert_array_equal(replay.slots_of(draws, mass, cumulative), [0, 0, 0, 2, 2, 0])
    # No mass before the slot drawn: the first slot with mass.
    np.testing.assert_array_equal(replay.slots_of(jnp.array([0.5]), jnp.array([0.0, 1.0]),
                                                  jnp.array([1e-7, 1.0])), [1])
    # No mass anywhere: the slot the search gives (the last one), as before.
    np.testing.assert_array_equal(replay.slots_of(jnp.array([0.0]), jnp.zeros(3),
                                                  jnp.zeros(3)), [2])


def test_the_weights_stay_finite_where_the_cumulative_sum_rounds():
    """A memory of 10,000 priorities whose float32 cumulative sum (as XLA computes it here)
    ends below the plain sum: draws in between fell past the last slot, a slot of zero mass,
    whose weight was infinite. Every weight is now finite and every slot drawn has mass."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        priority = (np.abs(rng.normal(size=10_000)) + 1e-6).astype(np.float32) ** 0.5
        priority[-1] = 0.0
        cumulative, total = jnp.cumsum(jnp.asarray(priority)), jnp.asarray(priority).sum()
        if float(total) > float(cumulative[-1]):
            break
    else:
        pytest.fail("no priorities whose cumulative sum ends below their sum")
    buffer = filled(10_000, 10_000, prioritized=True).replace(priority=jnp.asarray(priority))
    draws = jnp.array([float(cumulative[-1]), np.nextafter(float(total), 0)], jnp.float32)
    index = replay.slots_of(draws, buffer.priority, cumulative)
    assert (np.asarray(buffer.priority)[np.asarray(index)] > 0).all(), index
    _, weights = replay.sample_prioritized(buffer, jax.random.key(5), 4096, 1,
                                           jnp.float32(0.4))
    assert np.isfinite(np.asarray(weights)).all()


def test_prioritized_windows_never_start_at_the_newest():
    buffer = filled(5, 7, prioritized=True)
    index, _ = replay.sample_prioritized(buffer, jax.random.key(3), 3000, 3, jnp.float32(0.4))
    assert set(np.asarray(index).tolist()) == {2, 3, 4}


# ---------------------------------------------------------------- make_sampler


def test_per_beta_rises_linearly_to_one_over_the_run():
    # 0.4 + 0.6 * min(1, step / 100): 0.4, 0.55, 0.7, 1 at the end and after it
    for step, beta in ((0, 0.4), (25, 0.55), (50, 0.7), (100, 1.0), (200, 1.0)):
        np.testing.assert_allclose(replay.per_beta_at(jnp.int32(step), beta_start=0.4,
                                                      steps=100), beta, rtol=1e-6)


def test_priority_of_each_rule_by_hand():
    td_abs = jnp.array([[1.0, 4.0], [3.0, 2.0]])  # [H = 2, B = 2]
    np.testing.assert_array_equal(replay.PRIORITY_OF["long"](td_abs), [1.0, 4.0])
    np.testing.assert_array_equal(replay.PRIORITY_OF["max"](td_abs), [3.0, 4.0])
    np.testing.assert_array_equal(replay.PRIORITY_OF["mean"](td_abs), [2.0, 3.0])
    assert set(replay.PRIORITY_OF) == set(PRIORITIES)


def test_the_uniform_sampler_draws_transitions_and_keeps_the_buffer():
    buffer = filled(5, 7)
    sampler = replay.make_sampler(Config(batch_size=4))
    key = jax.random.key(5)
    drawn = sampler.sample(buffer, key, jnp.int32(0))
    assert drawn.weights is None and drawn.starts is None
    expected = replay.sample_uniform(buffer, key, 4)
    np.testing.assert_array_equal(drawn.batch.reward, expected.reward)
    assert sampler.reprioritize(buffer, drawn, jnp.ones((2, 4))) is buffer


def test_the_window_sampler_draws_n_step_windows_from_startable_slots():
    buffer = filled(5, 7)  # slots hold t = 5, 6, 2, 3, 4; t = 2, 3, 4 can start a window
    drawn = replay.make_sampler(Config(batch_size=64, n_step=3)).sample(
        buffer, jax.random.key(6), jnp.int32(0))
    assert drawn.weights is None
    assert set(np.asarray(drawn.starts).tolist()) <= {2, 3, 4}
    # Each window's rewards are t, t + 1, t + 2 from its start's t (= its reward).
    start_t = np.asarray(buffer.data.reward)[np.asarray(drawn.starts)]
    np.testing.assert_array_equal(drawn.batch.reward, start_t[:, None] + np.arange(3))


def test_the_prioritized_sampler_by_hand():
    # Only slot 3 has a priority: every draw is slot 3, its weight (N P)^-β / max = 1.
    buffer = filled(5, 5, prioritized=True).replace(
        priority=jnp.array([0.0, 0.0, 0.0, 2.0, 0.0]))
    sampler = replay.make_sampler(Config(batch_size=3, per=True, per_priority="max",
                                         per_alpha=1.0))
    drawn = sampler.sample(buffer, jax.random.key(7), jnp.int32(10))
    np.testing.assert_array_equal(drawn.starts, [3, 3, 3])
    np.testing.assert_array_equal(drawn.weights, [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(drawn.batch.reward, [3.0, 3.0, 3.0])  # 1-step: transitions
    # "max" over the heads' |δ| [H = 2, B = 3]: max(0.5, 1.5) = 1.5, p = (1.5 + 1e-6)^1
    buffer = sampler.reprioritize(buffer, drawn, jnp.array([[0.5, 0.5, 0.5],
                                                            [1.5, 1.5, 1.5]]))
    np.testing.assert_allclose(buffer.priority, [0.0, 0.0, 0.0, 1.500001, 0.0], rtol=1e-6)
    # New transitions now get 1.500001, the largest so far (it was 1, a new slot's start).
    np.testing.assert_allclose(buffer.max_priority, 1.500001, rtol=1e-6)
