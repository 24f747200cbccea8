"""A study as a file (`npvdqn study --spec`, npvdqn.experiments.spec): the issue's shape works as
written, a bad spec is one line and exit code 2 before anything is written, and a small spec
study runs end to end (Ray tasks, resumable, `npvdqn report`)."""

from __future__ import annotations

import copy
import json
import pathlib
import shutil
import tomllib

import pytest
from conftest import requires

from npvdqn.cli import main
from npvdqn.errors import ConfigError
from npvdqn.experiments.spec import load_spec

TWO_AGENTS = '''
name = "two-agents"
seeds = 3                 # or [seeds] with a power rule
delta = 0.05              # equivalence margin, normalised
[base]                    # Config fields every agent shares
train_every = 10
[[environments]]
env = "gymnax:Acrobot-v1"
steps = 3000
random = -500.0           # normalisation; computed (random policy) when absent
best = -80.0              # required unless the environment knows its own
[[agents]]
name = "dqn"
algo = "dqn"
[[agents]]
name = "npv"
algo = "npv"
gamma_short = 0.7
[[hypotheses]]
x = "npv"
y = "dqn"
metric = "final"          # or "auc"
test = "difference"       # or "equivalence"
'''
SOURCE = tomllib.loads(TWO_AGENTS)
POWERED_SPEC_PATH = (pathlib.Path(__file__).resolve().parents[1] / "src" / "npvdqn"
                     / "experiments" / "powered.toml")


def test_the_issues_spec_works_as_written(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text(TWO_AGENTS)
    spec = load_spec(path)
    assert spec == load_spec(SOURCE)  # a dict of the same shape is the same spec
    (env,), (dqn, npv) = spec.environments, spec.agents
    assert (env.name, env.steps, env.random, env.best) == ("acrobot-v1", 3000, -500.0, -80.0)
    (h,) = spec.hypotheses
    assert (h.key, h.x, h.y, h.metric, h.test, h.delta, h.family) == (
        "H1", "npv", "dqn", "final", "difference", 0.05, "difference")
    config = spec.config(env, npv, seeds=3)
    assert (config.env, config.steps, config.seeds, config.train_every, config.gamma_short) == (
        "gymnax:Acrobot-v1", 3000, 3, 10, (0.7,))
    # Learning starts at max(batch size 32, 2% of 3,000 = 60) = 60, inside the budget.
    assert config.learning_starts == 60 and config.eval_every == 300
    assert spec.config(env, dqn, seeds=3).algo == "dqn"


def test_an_environment_that_knows_its_best_needs_none():
    source = copy.deepcopy(SOURCE)
    source["environments"] = [{"env": "cartpole", "steps": 1000}]
    (env,) = load_spec(source).environments
    assert env.best == 500.0 and env.random is None


def test_a_hypothesis_with_lists_is_one_test_per_metric_and_test():
    source = copy.deepcopy(SOURCE)
    source["hypotheses"] = [{"x": "npv", "y": "dqn", "metric": ["final", "auc"],
                             "test": ["difference", "equivalence"], "caveat": "read me"}]
    found = [(h.key, h.metric, h.test, h.family, h.caveat) for h in load_spec(source).hypotheses]
    assert found == [("H1", "final", "difference", "difference", "read me"),
                     ("H1", "final", "equivalence", "equivalence", "read me"),
                     ("H1", "auc", "difference", "difference", "read me"),
                     ("H1", "auc", "equivalence", "equivalence", "read me")]


def test_a_permutation_test_names_its_direction_and_may_name_one_environment():
    source = copy.deepcopy(SOURCE)
    source["hypotheses"] = [{"x": "npv", "y": "dqn", "test": "permutation",
                             "direction": "lower", "env": "acrobot-v1"}]
    (h,) = load_spec(source).hypotheses
    assert (h.test, h.direction, h.env, h.claim) == (
        "permutation", -1, "acrobot-v1", "npv scores lower than dqn")
    source["hypotheses"][0].pop("direction")
    with pytest.raises(ConfigError, match=r"hypotheses\[0\]\.direction=None"):
        load_spec(source)


def _edited(edit) -> dict:
    source = copy.deepcopy(SOURCE)
    edit(source)
    return source


@pytest.mark.parametrize("edit, words", [
    (lambda s: s.update(colour="red"), "invalid spec.colour='red': unknown key"),
    (lambda s: s["agents"][1].update(gamma_shrt=0.7),
     "invalid agents[1].gamma_shrt=0.7: unknown key"),
    (lambda s: s["hypotheses"][0].update(y="ppo"),
     "invalid hypotheses[0].y='ppo': names no agent of the spec"),
    (lambda s: s["environments"][0].pop("best"),
     "invalid environments[0].best=None: required: gymnax:Acrobot-v1 does not know its best"),
    (lambda s: s["hypotheses"][0].update(test="bigger"), "invalid hypotheses[0].test='bigger'"),
    (lambda s: s["agents"][1].update(gamma_short=1.5), "invalid agents[npv].gamma_short"),
    (lambda s: s["base"].update(steps=10), "invalid base.steps=10: set by the spec itself"),
    (lambda s: s.update(tuning={"agent": "ppo", "seeds": 1, "grid": [{"lr": 1e-3}]}),
     "invalid tuning.agent='ppo': names no agent of the spec"),
    (lambda s: s.update(tuning={"agent": "dqn", "seeds": 1, "grid": []}),
     "invalid tuning.grid=[]: must list one or more tables"),
    (lambda s: s.update(tuning={"agent": "dqn", "seeds": 1, "grid": [{"gamma_short": 0.5}]}),
     "invalid agents[npv].gamma_short=0.7: is tuned (tuning.grid sets it)"),
    (lambda s: s.update(tuning={"agent": "dqn", "seeds": 1, "grid": [{"lr_typo": 1}]}),
     "invalid tuning.grid[0].lr_typo=1: unknown key"),
    (lambda s: s.update(tuning={"agent": "dqn", "seeds": 0, "grid": [{"lr": 1e-3}]}),
     "invalid tuning.seeds=0: must be an integer >= 1"),
    (lambda s: s.update(tuning={"agent": "dqn", "seeds": 1, "grid": [{"lr": -1.0}]}),
     "invalid agents[dqn].lr on acrobot-v1 with tuning.grid[0]=-1.0"),
    (lambda s: s.update(tuning={"agent": "dqn", "seeds": 1, "metric": ["final", "auc"],
                                "grid": [{"lr": 1e-3}]}), "invalid tuning.metric"),
    (lambda s: s.update(seeds=1), "invalid spec.seeds=1: must be an integer >= 2"),
    (lambda s: s["agents"][0].update(learner="dqn"),
     "invalid agents[dqn].learner='dqn': is for a staged suite's agents"),
    (lambda s: s["environments"][0].update(min_reward=1.0, max_reward=0.0),
     "invalid environments[0].min_reward=1.0: must be <= max_reward (0.0)"),
])
def test_a_bad_spec_is_refused_naming_it(edit, words):
    with pytest.raises(ConfigError) as error:
        load_spec(_edited(edit))
    assert words in str(error.value) and "\n" not in str(error.value), str(error.value)


@pytest.mark.parametrize("text, words", [
    (TWO_AGENTS.replace('name = "npv"', 'name = "npv"\nlr_typo = 1'),
     "invalid agents[1].lr_typo=1: unknown key"),
    (TWO_AGENTS.replace('steps = 3000', 'steps = 3000 ]'), "is not TOML"),
    (TWO_AGENTS.replace('gymnax:Acrobot-v1', 'gymnax:Acrobat-v1'),
     "invalid environments[acrobat-v1].env='gymnax:Acrobat-v1': not a gymnax id"),
])
def test_a_bad_spec_file_is_one_line_and_exit_2_before_anything(tmp_path, capsys, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["study", "--spec", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and err.count("\n") == 0, err
    assert not out.exists()


def test_a_spec_refuses_the_suites_flags(tmp_path, capsys):
    path = tmp_path / "two.toml"
    path.write_text(TWO_AGENTS)
    assert main(["study", "--spec", str(path), "--out", str(tmp_path / "o"), "--quick"]) == 2
    assert "names its own study; drop --quick" in capsys.readouterr().err


SMALL = '''
name = "small"
seeds = 2
[base]
hidden = [16]
[[environments]]
env = "cartpole"
steps = 600
random = 22.0
max_reward = 1.0
[[agents]]
name = "dqn"
algo = "dqn"
[[agents]]
name = "npv"
algo = "npv"
rule = "intent"
ambiguity = "gap"
[[hypotheses]]
x = "npv"
y = "dqn"
[[hypotheses]]
x = "npv"
y = "dqn"
metric = "auc"
test = "equivalence"
delta = 0.1
[tuning]
agent = "dqn"
seeds = 1
metric = "auc"
grid = [{ lr = 1e-3 }, { lr = 5e-4 }]
'''


@requires("ray", "sweep")
def test_a_small_spec_study_end_to_end(tmp_path, capsys):
    path, out = tmp_path / "small.toml", tmp_path / "study"
    path.write_text(SMALL)
    assert main(["study", "--spec", str(path), "--out", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert report.startswith("# small\n\n**The answer.** 1 environment (cartpole), 2 seeds")
    for line in ("| p | p (Holm) | D [90% CI] | p TOST | p TOST (Holm) | verdict |",
                 "| H1 | npv differs from dqn | final | npv − dqn | ",
                 "| H2 | npv is within ±δ of dqn | auc | npv − dqn | — | — | — | ",
                 "against ±δ (δ = 0.1)", "(difference: 1 test, equivalence: 1 test)",
                 "| H1 | npv − dqn | cartpole | — | — |"):
        assert line in report
    assert "Q ≤ 100.00 (1/(1−γ) × 1, γ = 0.99)." in report
    for name in ("differences", "per_env"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 5_000
    assert json.loads((out / "normalisation.json").read_text())["cartpole"]["random"] == 22.0
    # The tuning stage: dqn on each grid point (seed 2000); the point of the higher mean auc
    # is every agent's lr.
    tuning = json.loads((out / "tuning.json").read_text())["cartpole"]
    aucs = [point["auc"] for point in tuning["grid"]]
    assert tuning["chosen"] == f"grid-{aucs.index(max(aucs))}"
    for name in ("grid-0", "grid-1"):
        config = json.loads((out / "tuning/cartpole" / name / "config.json").read_text())["config"]
        assert (config["seed"], config["seeds"], config["algo"]) == (2000, 1, "dqn")
    for agent in ("dqn", "npv"):
        config = json.loads((out / "runs/cartpole" / agent / "config.json").read_text())["config"]
        assert config["lr"] == tuning["settings"]["lr"]
    assert "## Tuning" in report and f"| cartpole | {tuning['chosen']} | lr=" in report
    # Run again: both cells are finished, nothing trains, the report is the same.
    capsys.readouterr()
    assert main(["study", "--spec", str(path), "--out", str(out)]) == 0
    assert "2 cells, 2 finished already" in capsys.readouterr().out
    before = report.split("## Settings")[0]
    assert (out / "report.md").read_text().split("## Settings")[0] == before
    assert main(["report", "--out", str(out)]) == 0
    assert (out / "report.md").read_text().split("## Settings")[0] == before
    # A cell gone: the report names it and stays as it was (it reports complete studies only).
    shutil.rmtree(out / "runs" / "cartpole" / "npv")
    written = (out / "report.md").read_bytes()
    capsys.readouterr()
    assert main(["report", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"npvdqn: error: invalid out='{out}': cell cartpole/npv is missing (no "
        f"{out / 'runs' / 'cartpole' / 'npv'}); run the study again to train it: a report needs "
        "every cell"]
    assert (out / "report.md").read_bytes() == written
    # A tuning record whose choice is no point of the grid: refused, the report as it was.
    record = json.loads((out / "tuning.json").read_text())
    record["cartpole"]["settings"] = {"lr": 0.7}
    (out / "tuning.json").write_text(json.dumps(record))
    assert main(["report", "--out", str(out)]) == 2
    assert "the choice for cartpole ({'lr': 0.7}) is no point of the spec's tuning grid" in \
        capsys.readouterr().err
    assert (out / "report.md").read_bytes() == written


def test_the_core_study_file_trains_the_core_study_s_cells():
    """experiments/core.toml through the spec engine gives every cell the Config that
    `npvdqn study` trained (results/study's config.json files), mix's per-environment rates
    included; the powered file's gridworld reference is the γ = 0.99-optimal return."""
    from npvdqn.config import Config
    from npvdqn.envs.gridworld import discounted_optimal_return
    from npvdqn.experiments.presets import CORE_SPEC, MIX_P, POWERED_SPEC, SUITES, study_config

    committed = pathlib.Path(__file__).resolve().parents[1] / "results" / "study" / "runs"
    for env, suite_env in zip(CORE_SPEC.environments, SUITES["core"], strict=True):
        for agent in CORE_SPEC.agents:
            config = CORE_SPEC.config(env, agent, seeds=10)
            assert config == study_config(suite_env, agent.name)
            stored = json.loads((committed / env.name / agent.name / "config.json").read_text())
            assert config == Config.from_dict(stored["config"]), (env.name, agent.name)
    assert MIX_P["mountaincar"] == 0.034  # the pilot's rate, written in the file
    gridworld = next(e for e in POWERED_SPEC.environments if e.name == "gridworld")
    assert gridworld.best == float(discounted_optimal_return(0.99))


def test_the_powered_study_file_is_run_by_its_suite(tmp_path, capsys):
    from npvdqn.experiments.presets import POWERED_SPEC

    assert main(["study", "--spec", str(POWERED_SPEC_PATH), "--out", str(tmp_path / "o")]) == 2
    assert "run it with `npvdqn study --suite powered`" in capsys.readouterr().err
    assert POWERED_SPEC.suite == "powered" and not (tmp_path / "o").exists()
