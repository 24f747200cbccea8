"""The compiled trainer: determinism, seeds, finite metrics, the selector, the replay flags."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

import npvdqn
from npvdqn.core.agent import HEAD_METRICS, SHARED_METRICS, UpdateMetrics
from npvdqn.io import tables
from npvdqn.runners.base import PeriodOutput, TrainOutput
from npvdqn.runners.compiled import make_train, seed_keys
from npvdqn.runners.step import StepRecord

SMALL = dict(steps=3_000, learning_starts=500, eval_every=1_500, eval_episodes=2, log_every=500)


@pytest.fixture(scope="module")
def grid_npv():
    cfg = npvdqn.Config(env="gridworld", algo="npv", seeds=2, grid_max_steps=200, **SMALL)
    return cfg, npvdqn.train(cfg)


@pytest.fixture(scope="module")
def cartpole_npv():
    cfg = npvdqn.Config(env="cartpole", algo="npv", seeds=2, **SMALL)
    return cfg, npvdqn.train(cfg)


def test_two_seeds_differ(grid_npv):
    _, result = grid_npv
    by_seed = [g["return"].to_numpy() for _, g in result.episodes.groupby("seed")]
    assert not np.array_equal(by_seed[0], by_seed[1])


def test_same_seed_twice_is_identical(tmp_path, grid_npv):
    cfg, result = grid_npv
    again = npvdqn.train(cfg, out=tmp_path / "again")
    first = npvdqn.write_run(result, tmp_path / "first")
    for name in ("episodes.csv", "evals.csv", "train_log.csv"):
        assert (first / name).read_bytes() == (tmp_path / "again" / name).read_bytes(), name
    assert again.summary["final_eval_return_mean"] == result.summary["final_eval_return_mean"]


def test_a_seed_is_the_same_run_in_any_batch(grid_npv):
    cfg, result = grid_npv
    alone = npvdqn.train(dataclasses.replace(cfg, seed=1, seeds=1))
    batched = result.episodes[result.episodes["seed"] == 1].reset_index(drop=True)
    np.testing.assert_allclose(alone.episodes["return"], batched["return"], rtol=1e-5)


def test_metrics_are_finite_once_learning(grid_npv, cartpole_npv):
    for _, result in (grid_npv, cartpole_npv):
        log = result.train_log[result.train_log["updates"] > 0]
        assert len(log) > 0
        numeric = log.drop(columns=["seed", "step", "updates"]).to_numpy()
        assert np.isfinite(numeric).all()
        assert np.isfinite(result.episodes["return"]).all()
        assert np.isfinite(result.evals["return"]).all()


def test_tables_have_the_promised_columns(grid_npv):
    _, result = grid_npv
    assert {"seed", "episode", "step", "return", "length", "terminated",
            "short_frac"} <= set(result.episodes.columns)
    assert {"seed", "step", "episode", "return", "length"} <= set(result.evals.columns)
    # Episodes are numbered from 1 per seed, and `step` is the global step of their end.
    for _, g in result.episodes.groupby("seed"):
        assert g["episode"].tolist() == list(range(1, len(g) + 1))
        assert (np.diff(g["step"]) > 0).all() and g["step"].max() <= 3_000
    # 2 seeds x 2 evaluations x 2 episodes.
    assert len(result.evals) == 8 and sorted(result.evals["step"].unique()) == [1500, 3000]


def test_the_tables_columns_are_named_from_the_outputs_own_fields(grid_npv):
    config, result = grid_npv
    assert tuple(result.episodes.columns) == tables.EPISODE_COLUMNS
    assert tuple(result.evals.columns) == tables.EVAL_COLUMNS
    assert tuple(result.train_log.columns) == tables.train_log_columns(config)
    assert set(tables.EPISODE_FIELDS.values()) <= set(StepRecord._fields)
    assert set(tables.EVAL_FIELDS.values()) <= set(PeriodOutput._fields) & set(
        TrainOutput._fields)
    assert {*HEAD_METRICS, *SHARED_METRICS, "updated"} == set(UpdateMetrics._fields)
    three = npvdqn.Config(algo="npv", gamma_short=(0.9, 0.7))
    heads = [f"{m}_{h}" for h in ("long", "short1", "short2")
             for m in ("loss", "target_var", "q_mean")]
    assert tables.train_log_columns(three) == ("seed", "step", "updates", *heads,
                                                "target_var_short_sameq", "epsilon")
    assert [c.tag for c in tables.metric_columns(three)][2:5] == [
        "q_mean/long", "loss/short1", "target_var/short1"]


def test_cartpole_paper_rule_never_takes_the_short_action(cartpole_npv):
    # Two actions: `second` is `min`, so ratio is 0 for both networks (docs/decisions.md).
    _, result = cartpole_npv
    assert (result.episodes["short_frac"] == 0).all()
    assert result.summary["short_frac"] == 0


def test_gridworld_paper_rule_takes_the_short_action_sometimes(grid_npv):
    _, result = grid_npv
    assert result.summary["short_frac"] > 0
    assert result.episodes["short_frac"].max() > 0


def test_dqn_records_no_short_action():
    cfg = npvdqn.Config(env="gridworld", algo="dqn", seeds=1, grid_max_steps=200, **SMALL)
    result = npvdqn.train(cfg)
    assert (result.episodes["short_frac"] == 0).all()
    assert "loss_short" not in result.train_log.columns


def test_truncation_is_never_stored_as_termination():
    # Five-step episodes that can never collect 100 goals: every episode is truncated.
    cfg = npvdqn.Config(env="gridworld", algo="dqn", seeds=1, grid_max_steps=5, grid_goals=100,
                        **SMALL)
    out = jax.jit(make_train(cfg))(seed_keys(cfg))
    assert not np.asarray(out.final.learner.buffer.data.terminated).any()
    assert not np.asarray(out.steps.terminated).any()
    assert np.asarray(out.steps.done).sum() == 3_000 // 5



def test_truncation_is_stored_as_termination_when_asked():
    # The same all-truncated episodes with the paper-literal option: each of the 3,000 / 5
    # truncations is stored as a termination, while the episodes table keeps the env's own flag.
    cfg = npvdqn.Config(env="gridworld", algo="dqn", seeds=1, grid_max_steps=5, grid_goals=100,
                        truncation_is_termination=True, **SMALL)
    out = jax.jit(make_train(cfg))(seed_keys(cfg))
    stored = np.asarray(out.final.learner.buffer.data.terminated)[0]
    np.testing.assert_array_equal(np.flatnonzero(stored), np.arange(4, 3_000, 5))
    assert not np.asarray(out.steps.terminated).any()
    assert np.asarray(out.steps.done).sum() == 3_000 // 5

def test_cartpole_terminations_are_stored(cartpole_npv):
    cfg, _ = cartpole_npv
    out = jax.jit(make_train(cfg))(seed_keys(cfg))
    stored = np.asarray(out.final.learner.buffer.data.terminated)
    assert stored.any()
    # Every stored termination is a real one: the stored next state is beyond the limits.
    next_obs = np.asarray(out.final.learner.buffer.data.next_obs)[stored]
    beyond = (np.abs(next_obs[:, 0]) > 2.4) | (np.abs(next_obs[:, 2]) > 12 * 2 * np.pi / 360)
    assert beyond.all()


def test_shared_trunk_layout_trains():
    cfg = npvdqn.Config(env="gridworld", algo="npv", layout="shared", seeds=1,
                        grid_max_steps=200, **SMALL)
    result = npvdqn.train(cfg)
    assert np.isfinite(result.train_log.dropna()["loss_short"]).all()
    assert result.summary["short_frac"] > 0
