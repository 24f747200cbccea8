"""Tests of npvdqn.runners.step: one training step (act, observe, update) on literal numbers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npvdqn.config import Config
from npvdqn.core.agent import make_agent
from npvdqn.runners.step import Action, EpisodeStats, add_to_episode, make_step


def train_step(**overrides):
    config = Config(learning_starts=3, target_update_every=4, batch_size=2, buffer_size=8,
                    hidden=(4,), **overrides)
    return config, make_step(config, make_agent(config, 2), (1,))


def test_a_step_adds_to_the_episode_by_hand():
    episode = EpisodeStats(jnp.float32(1.5), jnp.int32(2), jnp.int32(1), jnp.int32(0))
    action = Action(jnp.int32(1), jnp.int32(1), jnp.bool_(True))  # Q' acted, unlike Q
    ep, record = add_to_episode(episode, action, jnp.float32(0.5), jnp.bool_(False),
                                jnp.bool_(False))
    # return 1.5 + 0.5, length 2 + 1, short steps 1 + 1, differing steps 0 + 1
    assert (float(ep.ret), int(ep.length), int(ep.short_steps), int(ep.differ_steps)) == (
        2.0, 3, 2, 1)
    assert not bool(record.done)
    np.testing.assert_allclose([record.episode_short_frac, record.episode_differ_frac],
                               [2 / 3, 1 / 3], rtol=1e-6)


@pytest.mark.parametrize(("terminated", "truncated"), [(True, False), (False, True)])
def test_the_episode_restarts_where_it_ended_and_the_record_keeps_its_totals(terminated,
                                                                            truncated):
    episode = EpisodeStats(jnp.float32(4.0), jnp.int32(3), jnp.int32(0), jnp.int32(0))
    action = Action(jnp.int32(0), jnp.int32(0), jnp.bool_(False))
    ep, record = add_to_episode(episode, action, jnp.float32(1.0), jnp.bool_(terminated),
                                jnp.bool_(truncated))
    assert (float(ep.ret), int(ep.length)) == (0.0, 0)
    assert (bool(record.done), bool(record.terminated)) == (True, terminated)
    assert (float(record.episode_return), int(record.episode_length)) == (5.0, 4)
    assert float(record.episode_short_frac) == 0.0


def test_act_splits_the_seed_key_into_next_act_step_and_reset_keys():
    _, step = train_step()
    learner, _ = step.init(jax.random.key(0))
    next_key, _, step_key, reset_key = jax.random.split(learner.key, 4)
    after, action, env_keys = step.act(learner, jnp.zeros(1), jnp.float32(1.0))
    data = jax.random.key_data
    np.testing.assert_array_equal(data(after.key), data(next_key))
    np.testing.assert_array_equal(data(env_keys.step), data(step_key))
    np.testing.assert_array_equal(data(env_keys.reset), data(reset_key))
    assert int(action.action) in (0, 1)


@pytest.mark.parametrize(("paper_literal", "stored"), [(False, False), (True, True)])
def test_observe_stores_the_transition_and_cuts_the_bootstrap_by_termination(paper_literal,
                                                                            stored):
    _, step = train_step(truncation_is_termination=paper_literal)
    learner, _ = step.init(jax.random.key(0))
    action = Action(jnp.int32(1), jnp.int32(0), jnp.bool_(False))
    learner, _, record = step.observe(learner, EpisodeStats(*[jnp.zeros((), d) for d in (
        jnp.float32, jnp.int32, jnp.int32, jnp.int32)]), jnp.array([2.0]), action,
        jnp.float32(0.25), jnp.array([3.0]), jnp.bool_(False), jnp.bool_(True))
    data = learner.buffer.data
    assert (int(learner.buffer.size), int(learner.buffer.position)) == (1, 1)
    assert (float(data.obs[0, 0]), int(data.action[0]), float(data.reward[0]),
            float(data.next_obs[0, 0])) == (2.0, 1, 0.25, 3.0)
    # A time limit: stored as a cut bootstrap only when truncation_is_termination says so;
    # the record keeps the environment's own flag.
    assert (bool(data.terminated[0]), bool(data.truncated[0])) == (stored, True)
    assert (bool(record.done), bool(record.terminated)) == (True, False)


def test_update_learns_from_learning_starts_and_copies_targets_every_four_steps():
    config, step = train_step()
    learners, _ = jax.vmap(step.init)(jax.random.split(jax.random.key(1), 2))  # 2 seeds
    action = Action(jnp.zeros(2, jnp.int32), jnp.zeros(2, jnp.int32), jnp.zeros(2, bool))
    zero = EpisodeStats(*[jnp.zeros(2, d) for d in (jnp.float32, jnp.int32, jnp.int32,
                                                      jnp.int32)])
    for t in range(3):
        learners, _, _ = jax.vmap(step.observe)(
            learners, zero, jnp.full((2, 1), t, jnp.float32), action, jnp.ones(2),
            jnp.full((2, 1), t + 1, jnp.float32), jnp.zeros(2, bool), jnp.zeros(2, bool))
    data = jax.random.key_data
    # Step 1: (1 + 1) < learning_starts = 3, no gradient step; the learner is untouched.
    same, metrics = step.update(learners, jnp.int32(1))
    assert not metrics.updated.any() and float(metrics.loss.sum()) == 0.0
    np.testing.assert_array_equal(data(same.key), data(learners.key))
    # Step 2: 2 + 1 >= 3, one gradient step, the sample key split off the seed's key;
    # (2 + 1) % 4 != 0, so the targets keep their old values.
    learnt, metrics = step.update(learners, jnp.int32(2))
    assert metrics.updated.all() and metrics.loss.shape == (2, config.num_horizons)
    next_keys = jax.vmap(lambda k: jax.random.split(k)[0])(learners.key)
    np.testing.assert_array_equal(data(learnt.key), data(next_keys))
    online, target = (jax.tree.leaves(learnt.agent.params),
                      jax.tree.leaves(learnt.agent.target_params))
    assert any(not np.array_equal(o, t) for o, t in zip(online, target, strict=True))
    # Step 3: (3 + 1) % 4 == 0: after the gradient step the targets are the online networks.
    copied, _ = step.update(learnt, jnp.int32(3))
    for o, t in zip(jax.tree.leaves(copied.agent.params),
                    jax.tree.leaves(copied.agent.target_params), strict=True):
        np.testing.assert_array_equal(o, t)


def test_one_gradient_step_by_hand():
    """Q-networks that ignore the observation (every weight 0): Q = the output bias, so the
    step can be worked by hand. Online Q(s) = (1, 2), Q'(s) = (0.5, 0); targets Q̂(s') = (3, 1),
    Q̂'(s') = (0, 4). Three stored copies of (s=[2], a=0, r=1, s'=[3], not terminated), so any
    minibatch is two of them:
      y = 1 + 0.99 · max(3, 1) = 3.97,   y' = 1 + 0.7 · max(0, 4) = 3.8;
      loss = (3.97 − 1)² = 8.8209,        loss' = (3.8 − 0.5)² = 10.89 (the mean of equal terms);
      q_mean = (1, 0.5); every target variance 0 (equal transitions).
    Adam's first step moves each parameter by −lr · g / (|g| + ε) = −lr · sign(g): only the
    taken action's output biases have a gradient, 2 (Q − y) < 0, so they rise by lr = 0.5 and
    nothing else moves; the targets stay (3 % 4 != 0)."""
    config, step = train_step(lr=0.5)
    learners, _ = jax.vmap(step.init)(jax.random.split(jax.random.key(2), 1))  # one seed

    def with_biases(params, biases):  # every weight 0, output biases [S, H, A]
        zeroed = jax.tree.map(jnp.zeros_like, params)
        zeroed["params"]["Dense_1"]["bias"] = jnp.asarray(biases, jnp.float32)
        return zeroed

    agent = learners.agent.replace(
        params=with_biases(learners.agent.params, [[[1.0, 2.0], [0.5, 0.0]]]),
        target_params=with_biases(learners.agent.params, [[[3.0, 1.0], [0.0, 4.0]]]))
    learners = learners.replace(agent=agent)
    action = Action(jnp.zeros(1, jnp.int32), jnp.zeros(1, jnp.int32), jnp.zeros(1, bool))
    zero = EpisodeStats(*[jnp.zeros(1, d) for d in (jnp.float32, jnp.int32, jnp.int32,
                                                      jnp.int32)])
    for _ in range(3):
        learners, _, _ = jax.vmap(step.observe)(
            learners, zero, jnp.full((1, 1), 2.0), action, jnp.ones(1), jnp.full((1, 1), 3.0),
            jnp.zeros(1, bool), jnp.zeros(1, bool))
    learnt, metrics = step.update(learners, jnp.int32(2))  # 2 + 1 = learning_starts
    assert bool(metrics.updated[0])
    np.testing.assert_allclose(metrics.loss[0], [8.8209, 10.89], rtol=1e-5)
    np.testing.assert_allclose(metrics.q_mean[0], [1.0, 0.5], rtol=1e-6)
    np.testing.assert_allclose(metrics.target_var[0], [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(metrics.target_var_short_sameq[0], 0.0, atol=1e-6)
    after = learnt.agent.params["params"]
    # 1 + 0.5 and 0.5 + 0.5, up to float32's rounding of Adam's bias corrections (~3e-6).
    np.testing.assert_allclose(after["Dense_1"]["bias"][0], [[1.5, 2.0], [1.0, 0.0]], rtol=1e-5)
    for leaf in (after["Dense_0"]["kernel"], after["Dense_0"]["bias"],
                 after["Dense_1"]["kernel"]):
        np.testing.assert_array_equal(leaf, 0.0)
    for want, got in zip(jax.tree.leaves(agent.target_params),
                         jax.tree.leaves(learnt.agent.target_params), strict=True):
        np.testing.assert_array_equal(want, got)
