"""The second, powered study (`npvdqn study --suite powered`): its configs, rules and pipeline."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import requires

from npvdqn.analysis import scores
from npvdqn.cli import main
from npvdqn.experiments.presets import GRID, POWERED_AGENTS, START_SETTINGS, SUITES, powered_config
from npvdqn.jobs.powered import admitted

needs_study = requires("ray", "sweep")
CATCH = next(e for e in SUITES["powered"] if e.name == "catch")


def test_start_configuration_is_cleanrls():
    config = powered_config(CATCH, "dqn", {}, seed=1000, seeds=5)
    assert (config.lr, config.batch_size, config.buffer_size, config.train_every,
            config.target_update_every, config.hidden) == (2.5e-4, 128, 10_000, 10, 500,
                                                           (120, 84))
    assert config.learning_starts == 400  # 2% of the 20,000-step budget
    assert config.eval_every == 2_000 and config.eval_episodes == 30
    assert config.seed_list == [1000, 1001, 1002, 1003, 1004]


def test_every_agent_with_a_short_head_shares_the_trunk_and_the_frozen_settings():
    settings = GRID[5]  # lr 1e-3, a gradient step every environment step, Huber
    rates = {"p_mix": 0.2, "p_perturb": 0.07}
    for agent in POWERED_AGENTS:
        config = powered_config(CATCH, agent, settings, seed=0, seeds=3, rates=rates)
        assert (config.lr, config.train_every, config.loss) == (1e-3, 1, "huber")
        assert config.layout == ("shared" if agent != "dqn" else START_SETTINGS.get(
            "layout", "separate"))
    assert powered_config(CATCH, "mix", {}, seed=0, seeds=1, rates=rates).mix_p == 0.2
    assert powered_config(CATCH, "perturb", {}, seed=0, seeds=1, rates=rates).perturb_p == 0.07
    assert powered_config(CATCH, "npv-0.9", {}, seed=0, seeds=1).gamma_short == (0.9,)


def test_the_admission_rule():
    assert admitted({"final": 0.5, "auc": 0.9})
    assert not admitted({"final": 0.49, "auc": 0.3})  # DQN does not learn enough
    assert not admitted({"final": 1.0, "auc": 0.95})  # learning is over too soon


def test_grid_is_the_plans_eight_points():
    assert len(GRID) == 8 and len({tuple(sorted(p.items())) for p in GRID}) == 8
    assert {p["lr"] for p in GRID} == {2.5e-4, 1e-3}
    assert {p["train_every"] for p in GRID} == {1, 4}
    assert {p["loss"] for p in GRID} == {"mse", "huber"}


def test_fourrooms_is_scored_by_speed():
    fourrooms = next(e for e in SUITES["powered"] if e.name == "fourrooms")
    # 305 steps to the goal scores 1 − 305/500 = 0.39; running out of time scores 0.
    np.testing.assert_allclose(fourrooms.episode_scores([1.0, 0.0], [305, 500]), [0.39, 0.0])
    np.testing.assert_allclose(CATCH.episode_scores([1.0, -1.0], [9, 9]), [1.0, -1.0])


@needs_study
def test_quick_powered_study_end_to_end(tmp_path, capsys):
    out = tmp_path / "study2"
    assert main(["study", "--suite", "powered", "--quick", "--out", str(out)]) == 0
    tuning = json.loads((out / "tuning.json").read_text())
    assert set(tuning) == {"catch", "cliffwalking"}
    for entry in tuning.values():
        start = entry["start"]  # the grid where the final fails, budgets where only the auc
        assert bool(entry["grid"]) == (start["final"] < 0.5)
        assert bool(entry["budgets"]) == (start["final"] >= 0.5 and start["auc"] > 0.9)
        chosen = start if entry["chosen"] == "start" else next(
            g for g in entry["grid"] + entry["budgets"] if g["point"] == entry["chosen"])
        assert entry["admitted"] == admitted(chosen)
    pilot = json.loads((out / "pilot.json").read_text())
    for rates in pilot.values():
        assert 0 <= rates["p_perturb"] <= rates["p_mix"] <= 1
    power = json.loads((out / "power.json").read_text())
    assert power["seeds"] == 2 and power["alpha"] == pytest.approx(0.005)
    runs = {(c["env"], c["agent"]) for c in json.loads((out / "study.json").read_text())[
        "cells"].values()}
    assert runs == {(e, a) for e in tuning for a in POWERED_AGENTS}
    perturb = json.loads((out / "runs" / "catch" / "perturb" / "config.json").read_text())
    assert perturb["config"]["perturb_p"] == pilot["catch"]["p_perturb"]
    report = (out / "report.md").read_text()
    assert report.startswith("**This is a quick study")
    assert "## Tuning and admission" in report and "## Per environment" in report
    runs = len(list(out.rglob("summary.json")))  # tuning 2 + budgets/grid, pilot 2, cells 14
    assert f"Compute, compile and run seconds summed over its {runs} runs" in report
    # `npvdqn report` rebuilds it byte for byte from the files alone.
    assert main(["report", "--out", str(out)]) == 0
    assert (out / "report.md").read_text() == report
    # Run again: every run is finished, nothing trains.
    capsys.readouterr()
    assert main(["study", "--suite", "powered", "--quick", "--out", str(out)]) == 0
    assert "done in" not in capsys.readouterr().out


def test_powered_refuses_agents_and_pilot(tmp_path, capsys):
    assert main(["study", "--suite", "powered", "--agents", "dqn",
                 "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert "runs its own agents and pilot" in err and err.count("\n") == 0


def test_the_chosen_point_follows_the_plans_order():
    from npvdqn.jobs.powered import chosen_point

    ok, early, weak = {"final": 0.8, "auc": 0.5}, {"final": 0.9, "auc": 0.95}, {
        "final": 0.1, "auc": 0.1}
    assert chosen_point({"start": ok, "budgets": [], "grid": []})[0] == "start"
    budgets = [{"point": "steps-50000", "settings": {"steps": 50_000}, **early},
               {"point": "steps-20000", "settings": {"steps": 20_000}, **ok}]
    assert chosen_point({"start": early, "budgets": budgets, "grid": []})[:2] == (
        "steps-20000", {"steps": 20_000})
    grid = [{"point": "grid-0", "settings": {"lr": 1}, **weak},
            {"point": "grid-1", "settings": {"lr": 2}, **ok},
            {"point": "grid-2", "settings": {"lr": 3}, **ok}]  # a tie: the first wins
    assert chosen_point({"start": weak, "budgets": [], "grid": grid})[0] == "grid-1"
    assert chosen_point({"start": weak, "budgets": [], "grid": grid[:1]})[0] == "start"


def test_run_seconds_sums_every_runs_own_seconds(tmp_path):
    for name, compile_s, run_s in [("a", 1.5, 10.0), ("b/c", 0.5, 20.0)]:
        (tmp_path / name).mkdir(parents=True)
        (tmp_path / name / "summary.json").write_text(
            json.dumps({"compile_seconds": compile_s, "run_seconds": run_s}))
    (tmp_path / "d").mkdir()  # a run that never finished has no summary: not counted
    assert scores.run_seconds(tmp_path) == (2, 32.0)


def test_the_q_bound_is_what_the_rewards_allow():
    # +1 a step at γ = 0.99: Σ 0.99^t = 1 / 0.01 = 100 (CartPole; perturb's Q 102.37 is above).
    assert scores.q_bound(1.0, 0.99).value == pytest.approx(100.0)
    # Every reward ≤ −1: a return is at most its first reward, −1 (MountainCar).
    assert scores.q_bound(-1.0, 0.99).value == -1.0
    # One reward ≤ 1.1 an episode, the others ≤ 0: at most 1.1 (DiscountingChain).
    assert scores.q_bound(1.1, 0.99, once=True).value == 1.1
    assert scores.q_bound(None, 0.99) is None
