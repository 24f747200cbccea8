"""Seeds split over worker processes: the same run, bit for bit, as one process."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

import npvdqn
from npvdqn.config import ConfigError
from npvdqn.io.committed import batch_dependent_here
from npvdqn.runners.parallel import compile_waves, resolve_workers, split_seeds

SMALL = dict(steps=2_000, learning_starts=500, eval_every=1_000, eval_episodes=2, log_every=500)


def test_split_seeds_is_contiguous_and_complete():
    cfg = npvdqn.Config(seed=3, seeds=5, **SMALL)
    shares = split_seeds(cfg, 2)
    assert [(s.seed, s.seeds) for s in shares] == [(3, 3), (6, 2)]
    assert [s for share in shares for s in share.seed_list] == cfg.seed_list


def test_each_share_size_is_compiled_by_its_first_worker_the_rest_load_it():
    def waves(seeds, workers):
        return compile_waves(split_seeds(npvdqn.Config(seeds=seeds, **SMALL), workers))

    assert waves(10, 2) == [[0], [1]]  # 5 + 5
    assert waves(10, 3) == [[0, 1], [2]]  # 4 + 3 + 3
    assert waves(3, 3) == [[0], [1, 2]]
    assert waves(3, 2) == [[0, 1]]  # 2 + 1: nothing to share
    assert waves(1, 1) == [[0]]


def test_resolve_workers():
    assert resolve_workers(4, 3) == 3  # at most one per seed
    assert resolve_workers(1, 10) == 1
    assert 1 <= resolve_workers(0, 10) <= 10
    assert resolve_workers(0, 10, total_steps=20_000) == 1  # too small to pay
    with pytest.raises(ConfigError):
        resolve_workers(-1, 10)


def test_two_workers_give_the_one_process_run_bit_for_bit():
    cfg = npvdqn.Config(env="gridworld", algo="npv", seeds=3, grid_max_steps=200, **SMALL)
    one = npvdqn.train(cfg, workers=1)
    seen = []
    two = npvdqn.train(cfg, workers=2,
                       observers=[lambda done, output, runners: seen.append((done, runners))])
    for name in ("episodes", "evals", "train_log"):
        a, b = getattr(one, name), getattr(two, name)
        if name == "train_log" and batch_dependent_here():
            # This machine's arithmetic depends on the seed batch in the last bits
            # (npvdqn.io.committed, results/bits_by_machine.json): the log to rounding.
            assert a.columns.equals(b.columns) and a.index.equals(b.index), name
            np.testing.assert_allclose(a.to_numpy(float), b.to_numpy(float), rtol=1e-5,
                                       atol=1e-7, err_msg=name)
            continue
        assert a.equals(b), name
    assert [done for done, _ in seen] == [1, 2]
    final = seen[-1][1]
    assert final.obs.shape[0] == cfg.seeds
    assert jax.dtypes.issubdtype(final.learner.key.dtype, jax.dtypes.prng_key)
    alone = npvdqn.train(dataclasses.replace(cfg, seed=2, seeds=1), workers=1)
    np.testing.assert_array_equal(
        alone.episodes["return"],
        two.episodes[two.episodes["seed"] == 2]["return"].to_numpy())


def test_a_worker_that_dies_before_connecting_is_an_error_not_a_hang(tmp_path, monkeypatch):
    # The workers import a package that raises, so each exits with code 1 before its hello.
    (tmp_path / "npvdqn").mkdir()
    (tmp_path / "npvdqn" / "__init__.py").write_text("raise ImportError('broken worker')\n")
    from npvdqn.runners import parallel

    environment = parallel._worker_environment
    monkeypatch.setattr(parallel, "_worker_environment",
                        lambda: {**environment(), "PYTHONPATH": str(tmp_path)})
    config = npvdqn.Config(seeds=2, steps=2_000, learning_starts=500, eval_every=1_000)
    with pytest.raises(RuntimeError, match="exited with code 1 before it connected"):
        parallel.run_parallel(config, workers=2)
