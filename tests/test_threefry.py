"""The straight-line Threefry lowering (`threefry.py`): the same bits, fewer loops, JAX's rule
back afterwards."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.config import Config
from npvdqn.runners.compiled import CompiledRunner, make_train, seed_keys
from npvdqn.runners.threefry import _internals, unrolled_threefry


def draws(key):
    """What a training step draws: split keys, minibatch indices, uniforms."""
    key, sub = jax.random.split(key)
    return (jax.random.key_data(jax.random.split(key, 4)),
            jax.random.randint(sub, (32,), 0, 10_000), jax.random.uniform(sub, (7,)))


def lowered(key):
    """`draws` lowered as a new function (JAX caches the lowering of one it has seen)."""
    return jax.jit(lambda key: draws(key)).lower(key)


def test_the_straight_line_hash_draws_the_same_bits_without_a_loop():
    key = jax.random.key(123)
    stock = lowered(key)
    with unrolled_threefry() as swapped:
        straight = lowered(key)
    assert swapped  # this JAX has the internals the module expects
    assert "while" not in straight.as_text()
    if jax.default_backend() == "cpu":  # elsewhere JAX's own rule is straight-line already
        assert "while" in stock.as_text()
    for a, b in zip(stock.compile()(key), straight.compile()(key), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_jax_rule_is_back_after_the_block_even_after_an_error():
    table, primitive, _ = _internals()
    jax_rule = table[primitive]
    try:
        with unrolled_threefry():
            assert table[primitive] is not jax_rule
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    assert table[primitive] is jax_rule
    if jax.default_backend() == "cpu":
        assert "while" in lowered(jax.random.key(0)).as_text()


def test_the_period_program_runs_the_run_of_make_train_bit_for_bit():
    """CompiledRunner lowers with the straight-line hash, make_train with JAX's rule."""
    config = Config(env="cartpole", algo="npv", seeds=2, steps=1_200, eval_every=600,
                    learning_starts=200, target_update_every=100, eval_episodes=2)
    out, _ = CompiledRunner(config).run()
    reference = jax.jit(make_train(config))(seed_keys(config))
    for part in ("steps", "metrics", "eval_returns", "eval_lengths"):
        for a, b in zip(jax.tree.leaves(getattr(out, part)),
                        jax.tree.leaves(getattr(reference, part)), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    params = jax.tree.leaves(out.final.learner.agent.params)
    for a, b in zip(params, jax.tree.leaves(reference.final.learner.agent.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.asarray(out.metrics.updated).any() and jnp.isfinite(params[0]).all()
