"""The study (`npvdqn study`): its suite and cells, the random scores that normalise it, the
many-task statistics with hand-worked numbers, and the quick pipeline end to end (Ray tasks,
resume by skipping finished cells, the report and its figures, bad input in one line)."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from conftest import requires

from npvdqn.analysis import stats
from npvdqn.cli import main
from npvdqn.config import Config, ConfigError
from npvdqn.envs.gridworld import random_policy_return
from npvdqn.experiments.presets import AGENTS, MIX_P, SUITES
from npvdqn.jobs.study import Cell, greedy_share, learner_of, next_fitting, plan, progress
from npvdqn.runners import env_for
from npvdqn.runners.greedy import random_returns

needs_study = requires("ray", "sweep")


# ---- the suite and its cells ----

def test_the_core_plan_is_every_agent_on_every_environment():
    cells = plan("core")
    assert len(cells) == len(SUITES["core"]) * len(AGENTS) == 63
    assert {(c.env.name, c.agent) for c in cells} == {
        (e.name, a) for e in SUITES["core"] for a in AGENTS}
    for cell in cells:
        c = cell.config
        assert (c.seeds, c.seed, c.steps, c.num_evals) == (10, 0, cell.env.steps, 10)
        assert c.on_divergence == "warn"  # a divergence is a result of the study
        if cell.agent == "mix":
            assert c.mix_p == MIX_P[cell.env.name]
        if cell.env.name == "discountingchain":
            assert c.truncation_is_termination and "mapping_seed=2" in c.env
    # Same network, optimiser, replay and budget for every agent of an environment.
    shared = ("hidden", "lr", "buffer_size", "batch_size", "steps", "target_update_every")
    for env in SUITES["core"]:
        settings = {tuple(getattr(c.config, f) for f in shared) for c in cells
                    if c.env == env}
        assert len(settings) == 1, env.name


def test_the_quick_and_pilot_plans():
    quick = plan("core", quick=True)
    assert {c.env.name for c in quick} == {"gridworld", "discountingchain"}
    assert len(quick) == 2 * len(AGENTS) and all(c.config.seeds == 2 for c in quick)
    pilot = plan("core", pilot=True)
    assert {c.agent for c in pilot} == {"npv"} and len(pilot) == len(SUITES["core"])
    assert all(c.config.seed_list == [100, 101, 102] for c in pilot)
    assert len(plan("minatar")) == 4 * len(AGENTS)


@pytest.mark.parametrize("kwargs, field", [(dict(suite="atari"), "suite"),
                                           (dict(suite="core", agents=("dqn", "ppo")), "agents"),
                                           (dict(suite="core", agents=("dqn",), pilot=True),
                                            "agents")])
def test_bad_plans_are_refused(kwargs, field):
    suite = kwargs.pop("suite")
    with pytest.raises(ConfigError) as error:
        plan(suite, **kwargs)
    assert error.value.field == field


def test_greedy_share_is_one_minus_the_mean_epsilon():
    # ε falls 1 -> 0.05 over the first half, then stays: mean ε = ½·(1 + 0.05)/2 + ½·0.05.
    config = Config(steps=100_000)
    assert greedy_share(config) == pytest.approx(1 - 0.2875, abs=1e-4)


def test_random_scores_match_the_gridworlds_computed_random_policy():
    env, params = env_for(Config(env="gridworld"))
    returns = np.asarray(random_returns(env, params, jax.random.key(0), 2_000))
    se = returns.std(ddof=1) / np.sqrt(returns.size)
    assert abs(returns.mean() - random_policy_return()) < 4 * se, (returns.mean(), se)
    # CartPole's random policy: about 22 steps (Gymnasium's reference is 22 ± 0.3).
    env, params = env_for(Config(env="cartpole"))
    assert 20 < float(random_returns(env, params, jax.random.key(0), 2_000).mean()) < 24


@requires("gymnax", "gymnax")
def test_every_core_environment_builds_and_its_best_beats_random():
    for suite_env in SUITES["core"]:
        env, params = env_for(Config(env=suite_env.env))
        random = float(random_returns(env, params, jax.random.key(0), 200).mean())
        assert suite_env.best > random, suite_env.name


# ---- the many-task statistics, by hand ----

def test_aggregate_iqm_pools_the_tasks():
    # Pooled: 0 1 2 3 | 10 11 12 13; the middle half 2 3 10 11 -> 6.5.
    assert stats.aggregate_iqm_ci([[0, 1, 2, 3], [10, 11, 12, 13]]).estimate == 6.5
    assert stats.aggregate_difference_ci([[4, 4]], [[1, 1]]).estimate == 3.0


def test_aggregate_probability_of_improvement_averages_the_tasks():
    # Task 1: x (1, 2) against y (0, 3): 1>0, 1<3, 2>0, 2<3 -> 2/4. Task 2: 5 > 4 always -> 1.
    poi = stats.aggregate_poi_ci([[1, 2], [5, 5]], [[0, 3], [4, 4]])
    assert poi.estimate == pytest.approx(0.75)
    assert poi.low <= 0.75 <= poi.high


def test_performance_profile_counts_runs_above_each_tau():
    fraction, low, high = stats.performance_profile([[0.1, 0.5], [0.9, 1.0]],
                                                    np.array([0.0, 0.5, 0.95]))
    np.testing.assert_allclose(fraction, [1.0, 0.5, 0.25])
    assert np.all(low <= fraction) and np.all(fraction <= high)


def test_stratified_permutation_p():
    same = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    assert stats.stratified_permutation_p(same, same) == 1.0
    # x beats y by 10 in each of two tasks of 10 seeds: no within-task shuffle comes close.
    rng = np.random.default_rng(0)
    y = [rng.normal(0, 1, 10), rng.normal(50, 1, 10)]
    x = [t + 10 for t in y]
    assert stats.stratified_permutation_p(x, y) == pytest.approx(1 / (1 + stats.N_RESAMPLES))
    # Shifting one whole task does not move a within-task test.
    assert stats.stratified_permutation_p([x[0], x[1] + 100], [y[0], y[1] + 100]) < 0.01


# ---- the pipeline ----

@needs_study
def test_quick_study_end_to_end(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["study", "--quick", "--out", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert report.splitlines()[0].startswith("**This is a quick study") and \
        "verdicts mean nothing" in report.splitlines()[0]
    for name in ("aggregate", "profiles", "sample_efficiency", "per_env"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 10_000
    manifest = json.loads((out / "study.json").read_text())
    assert len(manifest["cells"]) == 14 and manifest["last_call"]["failed"] == []
    assert manifest["git_commit"] is not None and "jax" in manifest["versions"]
    normalisation = json.loads((out / "normalisation.json").read_text())
    assert set(normalisation) == {"gridworld", "discountingchain"}
    for entry in normalisation.values():
        assert entry["episodes"] == 10_000 and entry["best"] > entry["random"]
    for hypothesis in ("H1", "H2", "H3", "H4"):
        assert f"**{hypothesis}: " in report
    # Run again: every cell is finished, nothing trains, the report is the same.
    capsys.readouterr()
    assert main(["study", "--quick", "--out", str(out)]) == 0
    assert "(14 finished already)" in capsys.readouterr().out
    assert (out / "report.md").read_text().split("## Settings")[0] == report.split("## Settings")[0]
    # `npvdqn report` rebuilds it from the files alone.
    assert main(["report", "--out", str(out)]) == 0
    assert (out / "report.md").read_text().split("## Settings")[0] == report.split("## Settings")[0]
    # A full study refuses the quick one's folder, in one line, exit 2.
    capsys.readouterr()
    assert main(["study", "--out", str(out), "--agents", "dqn"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "holds a study with" in err and "--overwrite" in err


# ---- a time budget (--hours) ----

def test_a_budget_starts_the_costliest_cell_that_fits_with_its_margin():
    env = SUITES["core"][0]
    small, large = (Cell(env, name, Config(env="catch", seeds=seeds, steps=10_000))
                    for name, seeds in (("small", 10), ("large", 20)))
    unknown = Cell(env, "unknown", Config(env="cartpole", seeds=10, steps=10_000))
    rates = {learner_of(small.config): 0.001}  # s per seed-step: 100 s and 200 s
    cells = [small, unknown, large]
    assert next_fitting(cells, rates, left=250.0) is large  # 1.25 × 200 = 250
    assert next_fitting(cells, rates, left=249.9) is small
    assert next_fitting(cells, rates, left=124.9) is None  # 1.25 × 100 = 125
    assert next_fitting([unknown], rates, left=1e9) is None  # no estimate never fits
    twin = Cell(env, "twin", small.config)
    assert next_fitting([small, twin], rates, left=200.0) is small  # the first of a tie


def test_the_progress_line_counts_a_budget_s_waiting_cells_apart():
    env = SUITES["core"][0]
    a, b, c = (Cell(env, name, Config(env="catch", seeds=1, steps=10_000)) for name in "abc")
    done = a.work  # one cell's work done in 60 s: another takes 60 s, two 120 s (2 min)
    assert progress([a], [b], None, done, 60.0) == "2 left, about 2 min left"
    assert progress([a], [b], 1.0, done, 60.0) == "1 running, 1 waiting, about 60 s left"
    assert progress([a, b], [], None, 0, 5.0) == "2 left, time left unknown until a cell finishes"
    assert progress([], [b, c], 1.0, done, 100.0) == "0 running, 2 waiting"
    assert progress([], [], None, done, 100.0) == "0 left, done"
    assert progress([], [], 1.0, done, 100.0) == "0 running, 0 waiting, done"


def test_the_learner_of_a_run_is_its_env_kind_and_rainbow_parts():
    base = Config(env="catch")
    assert learner_of(base) == learner_of(Config(env="catch", algo="dqn", seeds=3, lr=1e-3))
    assert learner_of(base) != learner_of(Config(env="cartpole"))
    assert learner_of(base) != learner_of(Config(env="catch", algo="ppo"))
    assert learner_of(base) != learner_of(Config(env="catch", distributional="c51", noisy=True,
                                                 per=True))


@needs_study
def test_a_budget_trains_what_fits_and_the_same_command_goes_on(tmp_path, capsys):
    out, agents = tmp_path / "study", ["--agents", "dqn", "npv"]
    # A fresh folder: no finished run, so no estimate, so nothing starts; no report.
    assert main(["study", "--quick", "--out", str(out), *agents, "--hours", "1"]) == 0
    said = capsys.readouterr().out
    assert "time budget (--hours) is spent: 4 of 4 cells wait; 4 have no estimate" in said
    assert not (out / "runs").exists() and not (out / "report.md").exists()
    assert "stopped" in json.loads((out / "study.json").read_text())["last_call"]
    # One agent without a budget: its cells give each environment's estimate.
    assert main(["study", "--quick", "--out", str(out), "--agents", "dqn"]) == 0
    capsys.readouterr()
    # A budget too short for any cell: nothing starts, and none lacks an estimate.
    assert main(["study", "--quick", "--out", str(out), *agents, "--hours", "1e-7"]) == 0
    said = capsys.readouterr().out
    assert "spent: 2 of 2 cells wait (about 0.0 core-hours by OUT's runs); the same command " \
        "goes on" in said and "done in" not in said and "starting" not in said
    assert not (out / "runs" / "gridworld" / "npv").exists()
    # Enough of it: the rest trains and the report is written.
    assert main(["study", "--quick", "--out", str(out), *agents, "--hours", "1"]) == 0
    said = capsys.readouterr().out
    assert said.count("done in") == 2 and "spent" not in said and (out / "report.md").is_file()
    assert said.count("study: starting ") == 2 and "min of the budget left)" in said


@pytest.mark.parametrize("hours", ["0", "-1", "nan", "inf"])
def test_a_bad_budget_is_one_line(tmp_path, capsys, hours):
    for suite in ("core", "study3"):
        assert main(["study", "--suite", suite, "--out", str(tmp_path / "s"), "--hours",
                     hours]) == 2
        err = capsys.readouterr().err.strip()
        assert "invalid hours=" in err and "positive number of hours" in err, err
        assert err.count("\n") == 0 and not (tmp_path / "s").exists()


@needs_study
def test_ray_leaves_the_command_s_sigterm_handler_in_place():
    """ray.init sets a SIGTERM handler that exits without a word (exit code 15); the study
    keeps the command's own (npvdqn.cli: SIGTERM as Ctrl-C: the resume line, exit 143)."""
    import signal

    from npvdqn.jobs.study import start_ray, stop_ray

    def command_s(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, command_s)
    try:
        start_ray(None)
        assert signal.getsignal(signal.SIGTERM) is command_s
    finally:
        stop_ray()
        signal.signal(signal.SIGTERM, previous)


@pytest.mark.parametrize("argv, words", [
    (["--agents", "ppo"], "invalid agents='ppo'"),
    (["--pilot", "--agents", "dqn"], "the pilot runs the npv agent alone"),
])
def test_bad_study_flags_are_one_line(tmp_path, capsys, argv, words):
    assert main(["study", "--out", str(tmp_path / "s"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and err.count("\n") == 0
    assert not (tmp_path / "s").exists()


def test_a_file_as_out_is_refused(tmp_path, capsys):
    path = tmp_path / "file"
    path.write_text("x")
    assert main(["study", "--out", str(path)]) == 2
    assert "is a file" in capsys.readouterr().err
