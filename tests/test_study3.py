"""Study 3 (`npvdqn study --suite study3`, results/study3/PLAN.md): every cell's Config against
the plan's table, the environments' reward ranges against their code, the rules, the pipeline."""

from __future__ import annotations

import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import requires
from scipy import stats as scipy_stats

from npvdqn.cli import main
from npvdqn.config import Config, ConfigError
from npvdqn.core.schedules import growing_gamma_at
from npvdqn.envs.gridworld import PatrolGrid, PatrolGridState
from npvdqn.envs.toytext import make_toytext_env
from npvdqn.experiments.presets import (
    POWERED_SPEC,
    STUDY3_GRIDS,
    STUDY3_LEARNERS,
    STUDY3_PILOT_AGENTS,
    STUDY3_SPEC,
    SUITES,
    growths_to_gamma,
    powered_config,
    study3_config,
)
from npvdqn.jobs.study3 import (
    FIRST_HOLM_ALPHA,
    baseline_agent,
    fails_by_final_only,
)
from npvdqn.runners import env_for

needs_study = requires("ray", "sweep")
ROOT = pathlib.Path(__file__).resolve().parents[1]
STUDY2 = ROOT / "results" / "study2"
ENVS = {e.name: e for e in SUITES["study3"]}
SPEC_ENVS = {e.name: e for e in STUDY3_SPEC.environments}
FROZEN = json.loads((STUDY2 / "tuning.json").read_text())
BUDGETS = {"cartpole": 200_000, "acrobot": 200_000, "mountaincar": 200_000, "catch": 10_000,
           "gridworld": 50_000, "taxi": 200_000, "frozenlake": 50_000, "breakout": 500_000}
"""The plan's table of environments."""
SUPPORTS = {"cartpole": (0, 100), "acrobot": (-100, 0), "mountaincar": (-100, 0),
            "catch": (-100, 100), "gridworld": (-100 * math.sqrt(72), 0),
            "taxi": (-1000, 2000), "frozenlake": (0, 100), "breakout": (0, 100)}
"""The plan's C51 supports: [min(0, r_min), max(0, r_max)] / (1 − 0.99); the gridworld's
d_max = √(6² + 6²), the far corner of the 7×7 grid from a goal; MinAtar's r_max = 1."""
TWO_HEADS = ("npv", "rainbow-npv", "rainbow-aux", "ppo-npv", "ppo-aux")


def settings_on(env: str, rainbow: dict | None = None, ppo: dict | None = None) -> dict:
    return {"dqn": FROZEN[env]["settings"], "rainbow": rainbow or {}, "ppo": ppo or {}}


def test_the_environments_are_the_powered_studys_eight_at_their_frozen_budgets():
    powered = {e.name: e for e in POWERED_SPEC.environments}
    assert {e for e, t in FROZEN.items() if t["admitted"]} == set(BUDGETS)
    for name, env in SPEC_ENVS.items():
        assert env.steps == BUDGETS[name] == FROZEN[name]["settings"].get(
            "steps", powered[name].steps)
        assert (env.env, env.best, env.max_reward) == (powered[name].env, powered[name].best,
                                                       powered[name].max_reward)


@pytest.mark.parametrize("agent", list(STUDY3_LEARNERS))
def test_every_cell_of_the_full_study_has_the_plans_config(agent):
    for name, env in ENVS.items():
        config = study3_config(env, agent, settings_on(name), seed=0, seeds=23)
        learner = STUDY3_LEARNERS[agent]
        assert (config.steps, config.eval_every, config.eval_episodes, config.seed,
                config.seeds, config.gamma, config.on_divergence) == (
            BUDGETS[name], BUDGETS[name] // 10, 30, 0, 23, 0.99, "warn")
        if agent in TWO_HEADS:
            assert (config.layout, config.gamma_short) == ("shared", (0.7,))
        else:
            assert config.num_horizons == 1
        if agent in ("npv", "rainbow-npv"):
            assert (config.acting, config.rule, config.ambiguity, config.tau) == (
                "npv", "intent", "gap", 1.0)
        if learner != "ppo":  # the powered study's DQN cell, or Rainbow beside its settings
            dqn = powered_config(env, "dqn", FROZEN[name]["settings"], seed=0, seeds=23)
            assert (config.lr, config.train_every, config.batch_size, config.buffer_size,
                    config.target_update_every, config.hidden, config.learning_starts,
                    config.eps_start, config.eps_end, config.exploration_fraction) == (
                dqn.lr, dqn.train_every, 128, 10_000, 500, (120, 84), dqn.learning_starts,
                1.0, 0.05, 0.5)
        if learner == "rainbow":
            assert (config.distributional, config.atoms, config.double_q, config.dueling,
                    config.per, config.per_alpha, config.per_beta, config.n_step,
                    config.noisy, config.noisy_sigma0) == ("c51", 51, True, True, True, 0.5,
                                                           0.4, 3, True, 0.5)
            np.testing.assert_allclose((config.v_min, config.v_max), SUPPORTS[name])
        if learner == "ppo":
            assert (config.ppo_lr, config.ppo_anneal_lr, config.ppo_num_envs,
                    config.ppo_num_steps, config.ppo_epochs, config.ppo_minibatches,
                    config.ppo_gae_lambda, config.ppo_clip_eps, config.ppo_ent_coef,
                    config.ppo_vf_coef, config.ppo_max_grad_norm, config.ppo_hidden,
                    config.ppo_activation) == (2.5e-4, True, 4, 128, 4, 4, 0.95, 0.2, 0.01,
                                               0.5, 0.5, (64, 64), "tanh")
        assert Config.from_dict(config.to_dict()) == config  # each passes validation


@pytest.mark.parametrize("agent", ["dqn", "npv"])
def test_dqn_and_npv_are_the_powered_studys_committed_cells(agent):
    for name, env in ENVS.items():
        stored = json.loads((STUDY2 / "runs" / name / agent / "config.json").read_text())
        assert study3_config(env, agent, settings_on(name), seed=0, seeds=23) == \
            Config.from_dict(stored["config"]), name


def test_the_other_agents_follow_the_plans_table():
    catch = ENVS["catch"]
    config = study3_config(catch, "ppo-npv", settings_on("catch"), seed=0, seeds=1)
    # An actor head per horizon, eq. 10–11 on log-probabilities: `gap` does not apply.
    assert (config.algo, config.acting, config.rule, config.ambiguity) == (
        "npv-ppo", "npv", "intent", "range")
    for agent, algo in (("ppo-aux", "npv-ppo"), ("rainbow-aux", "npv")):  # learn, never act
        config = study3_config(catch, agent, settings_on("catch"), seed=0, seeds=1)
        assert (config.algo, config.acting) == (algo, "largest")
    assert {a: STUDY3_LEARNERS[a] for a in STUDY3_PILOT_AGENTS.values()} == {
        "dqn-growing": "dqn", "rainbow-npv": "rainbow", "ppo-npv": "ppo"}


def test_the_growing_discount_reaches_099_at_half_of_the_budget():
    # 1 − γ = 0.1 · 0.98ⁿ: 0.1 · 0.98¹¹³ = 0.0102 > 0.01 ≥ 0.1 · 0.98¹¹⁴ = 0.0099998.
    assert growths_to_gamma(Config()) == 114
    assert 0.1 * 0.98 ** 114 < 0.01 < 0.1 * 0.98 ** 113
    for name, env in ENVS.items():
        config = study3_config(env, "dqn-growing", settings_on(name), seed=0, seeds=1)
        assert (config.algo, config.gamma_schedule, config.gamma_start, config.gamma_growth,
                config.gamma_every) == ("dqn", "growing", 0.9, 0.98, BUDGETS[name] // 228)
        reached = 114 * config.gamma_every  # the first step whose γ is 0.99
        assert reached <= config.steps // 2 < reached + 228
        assert float(growing_gamma_at(config, reached)) == np.float32(0.99)
        assert float(growing_gamma_at(config, reached - 1)) < np.float32(0.99)


def test_each_grid_is_the_plans_four_points_in_order():
    assert STUDY3_GRIDS["rainbow"] == ({"lr": 2.5e-4, "train_every": 1},
                                       {"lr": 2.5e-4, "train_every": 10},
                                       {"lr": 1e-3, "train_every": 1},
                                       {"lr": 1e-3, "train_every": 10})
    assert [tuple(p.values()) for p in STUDY3_GRIDS["ppo"]] == [
        (2.5e-4, 4), (2.5e-4, 16), (1e-3, 4), (1e-3, 16)]
    for name, env in ENVS.items():
        for point in STUDY3_GRIDS["rainbow"]:
            config = study3_config(env, "rainbow", settings_on(name, rainbow=point), seed=3000,
                                   seeds=5)
            assert (config.lr, config.train_every) == (point["lr"], point["train_every"])
        for point in STUDY3_GRIDS["ppo"]:
            # 16 environments a seed need a tenth of the budget to be a multiple of 16: not on
            # the 10,000- and 50,000-step budgets (the plan's evaluations every tenth stand).
            if point["ppo_num_envs"] == 16 and (BUDGETS[name] // 10) % 16:
                with pytest.raises(ConfigError, match="eval_every"):
                    study3_config(env, "ppo", settings_on(name, ppo=point), seed=0, seeds=1)
                continue
            config = study3_config(env, "ppo-npv", settings_on(name, ppo=point), seed=0, seeds=1)
            assert (config.ppo_lr, config.ppo_num_envs) == tuple(point.values())


def test_the_reward_ranges_of_the_toytext_tables_and_the_gridworld_are_exact():
    for name in ("taxi", "frozenlake"):
        _, params = make_toytext_env(SPEC_ENVS[name].env.removeprefix("toytext:"))
        paid = np.asarray(params.reward)[np.asarray(params.probability) > 0]
        assert (paid.min(), paid.max()) == (SPEC_ENVS[name].min_reward,
                                            SPEC_ENVS[name].max_reward)
    grid, params = PatrolGrid(), PatrolGrid().default_params()
    cells = jnp.stack(jnp.meshgrid(jnp.arange(-3, 4), jnp.arange(-3, 4)), -1).reshape(-1, 2)

    def reward(cell, goal, action):
        state = PatrolGridState(cell.astype(jnp.int32), goal, jnp.int32(0), jnp.int32(0))
        return grid.step(jax.random.key(0), state, action, params)[2]

    every = jax.vmap(jax.vmap(jax.vmap(reward, (None, None, 0)), (None, 0, None)),
                     (0, None, None))(cells, jnp.arange(4), jnp.arange(4))  # [49, 4, 4]
    np.testing.assert_allclose([every.min(), every.max()],
                               [SPEC_ENVS["gridworld"].min_reward, 0.0], rtol=1e-6)


@pytest.mark.parametrize("name, attained", [("cartpole", (1.0, 1.0)), ("acrobot", (-1.0, None)),
                                            ("mountaincar", (-1.0, -1.0)), ("catch", (-1.0, 1.0)),
                                            ("breakout", (0.0, 1.0))])
def test_the_compiled_environments_pay_within_their_reward_range(name, attained):
    """Uniform-random episodes' rewards lie in [min_reward, max_reward], and reach the ends a
    random policy reaches (Acrobot's 0 comes only with a swing-up)."""
    env_spec = SPEC_ENVS[name]
    env, params = env_for(Config(env=env_spec.env))
    actions, limit = env.num_actions(params), int(params.max_steps)

    def episode(key):
        def step(carry, key):
            state, done = carry
            act_key, step_key = jax.random.split(key)
            action = jax.random.randint(act_key, (), 0, actions)
            _, state, reward, terminated, truncated = env.step(step_key, state, action, params)
            return (state, done | terminated | truncated), (reward, done)

        reset_key, key = jax.random.split(key)
        _, state = env.reset(reset_key, params)
        _, (rewards, ended) = jax.lax.scan(step, (state, jnp.bool_(False)),
                                           jax.random.split(key, limit))
        return rewards, ended  # [limit]: a step's reward, and whether the episode had ended

    rewards, ended = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.key(0), 64))
    paid = np.asarray(rewards)[~np.asarray(ended)]
    assert env_spec.min_reward <= paid.min() and paid.max() <= env_spec.max_reward
    low, high = attained
    assert paid.min() == low and (high is None or paid.max() == high)


def test_the_power_rule_is_the_plans():
    # Holm's first step over the twelve difference tests: α/12; z₀.₉₉₇₉ + z₀.₈ = 3.71.
    assert np.isclose(FIRST_HOLM_ALPHA, 0.05 / 12)
    z = scipy_stats.norm.ppf(1 - FIRST_HOLM_ALPHA / 2) + scipy_stats.norm.ppf(0.8)
    assert round(z, 2) == 3.71
    assert (STUDY3_SPEC.seeds.low, STUDY3_SPEC.seeds.high, STUDY3_SPEC.seeds.pilot) == (10, 23, 5)
    # y's variance on its tuning seeds, and the pilot agent's; H6's y is the pilot agent.
    assert {h.key: baseline_agent(h.x, h.y) for h in STUDY3_SPEC.hypotheses} == {
        "H1": "rainbow", "H2": "rainbow", "H3": "ppo", "H4": "ppo", "H5": "dqn", "H6": "npv"}


def test_the_hypotheses_are_two_families_of_twelve():
    found = [(h.key, h.x, h.y, h.metric, h.test) for h in STUDY3_SPEC.hypotheses]
    assert len(found) == 24 and {h.family for h in STUDY3_SPEC.hypotheses} == {
        "difference", "equivalence"}
    pairs = dict.fromkeys((key, x, y) for key, x, y, *_ in found)
    assert list(pairs) == [("H1", "rainbow-npv", "rainbow"), ("H2", "rainbow-aux", "rainbow"),
                           ("H3", "ppo-npv", "ppo"), ("H4", "ppo-aux", "ppo"),
                           ("H5", "dqn-growing", "dqn"), ("H6", "npv", "dqn-growing")]
    assert all(STUDY3_LEARNERS[x] == STUDY3_LEARNERS[y] for _, x, y in pairs)
    assert STUDY3_SPEC.delta == 0.05


def test_a_grid_is_tried_where_the_start_fails_by_its_final_score_only():
    assert fails_by_final_only({"final": 0.4, "auc": 0.3})
    assert not fails_by_final_only({"final": 0.6, "auc": 0.95})  # by its auc: not admitted
    assert not fails_by_final_only({"final": 0.4, "auc": 0.95})  # by both: not "only"
    assert not fails_by_final_only({"final": 0.5, "auc": 0.9})  # admitted


def test_study3_refuses_agents_and_pilot_and_a_file_as_out(tmp_path, capsys):
    assert main(["study", "--suite", "core", "--before-cells", "--out", str(tmp_path)]) == 2
    assert "only for a staged suite: powered, study3" in capsys.readouterr().err
    assert main(["study", "--suite", "study3", "--pilot", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert "invalid suite='study3': runs its own agents and pilot; drop --pilot" in err
    assert err.count("\n") == 0
    (tmp_path / "file").write_text("")
    assert main(["study", "--suite", "study3", "--out", str(tmp_path / "file")]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0


def test_the_study3_file_is_run_by_its_suite(tmp_path, capsys):
    path = ROOT / "src" / "npvdqn" / "experiments" / "study3.toml"
    assert main(["study", "--spec", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "run it with `npvdqn study --suite study3`" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@needs_study
def test_quick_study3_end_to_end(tmp_path, capsys):
    out = tmp_path / "study3"
    # --before-cells: every stage up to the power analysis, no cell trained (the plan's dated
    # section is written there); the same command without it goes on from there.
    assert main(["study", "--suite", "study3", "--quick", "--before-cells", "--out",
                 str(out)]) == 0
    assert (out / "power.json").is_file() and not (out / "runs").exists()
    assert not (out / "report.md").exists()
    assert "stopped before the cells (--before-cells)" in capsys.readouterr().out
    assert main(["study", "--suite", "study3", "--quick", "--out", str(out)]) == 0
    went_on = capsys.readouterr().out
    assert "done in" in went_on and "(tuning/" not in went_on and "(pilot/" not in went_on
    tuning = json.loads((out / "tuning.json").read_text())
    assert set(tuning) == {"catch", "cartpole"}
    for name, entry in tuning.items():
        assert set(entry) == {"dqn", "rainbow", "ppo"}
        assert entry["dqn"]["settings"] == FROZEN[name]["settings"] and entry["dqn"]["admitted"]
        for learner in ("rainbow", "ppo"):
            choice = entry[learner]
            tried = bool(choice["grid"] or choice["not_tried"])
            assert tried == fails_by_final_only(choice["start"])
            chosen = choice["start"] if choice["chosen"] == "start" else next(
                g for g in choice["grid"] if g["point"] == choice["chosen"])
            assert choice["admitted"] == (chosen["final"] >= 0.5 and chosen["auc"] <= 0.9)
    normalisation = json.loads((out / "normalisation.json").read_text())
    powered = json.loads((STUDY2 / "normalisation.json").read_text())
    assert normalisation["catch"]["random"] == powered["catch"]["random"]
    pilot = json.loads((out / "pilot.json").read_text())
    for name, agents in pilot.items():
        assert set(agents) == {agent for learner, agent in STUDY3_PILOT_AGENTS.items()
                               if tuning[name][learner]["admitted"]}
    power = json.loads((out / "power.json").read_text())
    assert power["seeds"] == 2 and power["alpha"] == pytest.approx(0.05 / 12)
    assert set(power["hypotheses"]["H5"]["variances"]) == {"catch", "cartpole"}
    cells = json.loads((out / "study.json").read_text())["cells"].values()
    assert {(c["env"], c["agent"]) for c in cells} == {(e, a) for e in tuning
                                                       for a in STUDY3_LEARNERS}
    growing = json.loads((out / "runs/catch/dqn-growing/config.json").read_text())["config"]
    rainbow = json.loads((out / "runs/catch/rainbow/config.json").read_text())["config"]
    assert growing["gamma_every"] == 2_000 // 228 and (rainbow["v_min"], rainbow["v_max"]) == (
        -100.0, 100.0)
    discounts = json.loads((out / "discounts.json").read_text())["catch"]["agents"]
    assert set(discounts) == {"dqn", "npv", "dqn-growing"}
    assert discounts["dqn"] == [[pytest.approx(0.99)]] * 10
    assert discounts["npv"] == [[pytest.approx(0.99), pytest.approx(0.7)]] * 10
    # Evaluation 5 is at half of the budget, where the growing discount has reached 0.99.
    growing = [heads[0] for heads in discounts["dqn-growing"]]
    assert growing[0] < growing[3] < 0.99 and growing[4:] == [pytest.approx(0.99)] * 6
    reuse = json.loads((out / "reuse.json").read_text())
    assert {(e, a) for e, agents in reuse.items() for a in agents} == {
        (e, a) for e in tuning for a in ("dqn", "npv")}
    assert not any(v["identical"] for agents in reuse.values() for v in agents.values())
    report = (out / "report.md").read_text()
    assert report.startswith("**This is a quick study")
    for heading in ("## Tuning and admission", "## The powered study's cells",
                    "## Per environment", "H5's and H6's discounts at each evaluation"):
        assert heading in report
    assert "H5 (dqn-growing − dqn, 2 environments): final D = " in report
    runs = len(list(out.rglob("summary.json")))
    assert f"Compute, compile and run seconds summed over its {runs} runs" in report
    # `npvdqn report` rebuilds it byte for byte from the files alone.
    assert main(["report", "--out", str(out)]) == 0
    assert (out / "report.md").read_text() == report
    # Run again: every run is finished, nothing trains.
    capsys.readouterr()
    assert main(["study", "--suite", "study3", "--quick", "--out", str(out)]) == 0
    assert "done in" not in capsys.readouterr().out
