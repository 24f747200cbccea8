"""`npvdqn bench`: the FLOP count, the peers' settings read back against the config, the share
of peak and its flag, the rounds' spread, PureJaxRL's gymnax check, bad input, and small runs
(their JSON keys and rows, not their timings)."""

from __future__ import annotations

import ast
import dataclasses
import json
import math
import sys
import types
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import requires

from npvdqn.cli import main
from npvdqn.config import Config, ConfigError
from npvdqn.core.schedules import learns_at
from npvdqn.jobs.bench import purejaxrl as purejaxrl_child
from npvdqn.jobs.bench.arithmetic import format_share, share_of_peak, step_flops, useful_flops
from npvdqn.jobs.bench.cases import FAMILY, timed_config
from npvdqn.jobs.bench.peers import (
    _child_env,
    purejaxrl_config,
    sb3_kwargs,
    time_purejaxrl,
    time_sb3,
)
from npvdqn.jobs.bench.purejaxrl import step_values, unpack_mismatch
from npvdqn.jobs.bench.rounds import same_round_ratios, summarise_rounds
from npvdqn.jobs.bench.tables import round_table
from npvdqn.runners import make_runner
from npvdqn.runners.threads import ONE_THREAD_XLA_FLAGS

needs_gymnax = requires("gymnax", "gymnax")
SETTINGS = ("issue", "study")


def test_step_flops_of_the_issue():
    # DQN, CartPole, MLP (120, 84), batch 32: 2·(4·120 + 120·84 + 84·2) = 21,456 FLOPs per
    # forward on one observation; an update is 3 forwards on 32 (target, online, weight
    # gradients) plus the input gradients 2·32·(120·84 + 84·2): 2,737,104 in all.
    act, with_update = step_flops(Config(algo="dqn"), 4, 2)
    assert (act, with_update) == (21_456, 2_737_104)
    assert step_flops(Config(algo="npv"), 4, 2) == (2 * act, 2 * with_update)


def test_useful_flops_count_the_updates_that_learns_at_makes():
    act, with_update = step_flops(Config(algo="dqn"), 4, 2)
    # Learning from step 1,000, every step, 20,000 steps: updates after steps 1,000 … 20,000,
    # 19,001 of them.
    issue = timed_config("issue", "cartpole", "dqn", 1, 20_000)
    assert useful_flops(issue, 4, 2) == 999 * act + 19_001 * with_update
    # Every 10 steps from step 405 (not a multiple of 10): after 410, 420, …, 2,000: 160.
    odd = Config(algo="dqn", steps=2_000, eval_every=2_000, learning_starts=405, train_every=10)
    assert useful_flops(odd, 4, 2) == 1_840 * act + 160 * with_update


def update_steps(start_after: int, every: int, steps: int) -> set[int]:
    """The 1-based steps t after which PureJaxRL and SB3 update: t > start_after, t % every == 0
    (PureJaxRL: `timesteps > LEARNING_STARTS & timesteps % TRAINING_INTERVAL == 0`; SB3: after
    each `train_freq` steps, once `num_timesteps > learning_starts`)."""
    return {t for t in range(1, steps + 1) if t > start_after and t % every == 0}


def npvdqn_update_steps(config: Config) -> set[int]:
    return {int(s) + 1 for s in np.flatnonzero(learns_at(config, np.arange(config.steps)))}


@pytest.mark.parametrize("settings", SETTINGS)
def test_sb3_settings_are_the_dqn_config(settings):
    config = timed_config(settings, "cartpole", "dqn", 1, 20_000)
    kwargs = sb3_kwargs(config, seed=3)
    assert kwargs["exploration_fraction"] == config.exploration_fraction == 0.5
    assert (kwargs["exploration_initial_eps"], kwargs["exploration_final_eps"]) == (
        config.eps_start, config.eps_end)
    assert kwargs["buffer_size"] == config.buffer_size == 10_000
    assert kwargs["learning_rate"] == config.lr
    assert kwargs["batch_size"] == config.batch_size
    assert kwargs["gamma"] == config.gamma
    assert kwargs["train_freq"] == (config.train_every, "step")
    assert kwargs["gradient_steps"] == 1
    assert kwargs["target_update_interval"] == config.target_update_every
    assert kwargs["tau"] == 1.0  # a hard copy
    assert kwargs["policy_kwargs"] == {"net_arch": [120, 84], "activation_fn": "ReLU"}
    assert kwargs["max_grad_norm"] == math.inf  # npvdqn does not clip
    assert (kwargs["seed"], kwargs["device"]) == (3, "cpu")
    # The same updates after the same steps (learning_starts is one less in SB3's terms).
    assert update_steps(kwargs["learning_starts"], config.train_every, config.steps) == \
        npvdqn_update_steps(config)
    if settings == "study":
        assert (config.train_every, config.batch_size, config.lr) == (10, 128, 2.5e-4)


@pytest.mark.parametrize("settings", SETTINGS)
def test_purejaxrl_settings_are_the_dqn_config(settings):
    config = timed_config(settings, "cartpole", "dqn", 1, 20_000)
    pjx = purejaxrl_config(config)
    assert (pjx["NUM_ENVS"], pjx["TOTAL_TIMESTEPS"]) == (1, config.steps)
    assert (pjx["BUFFER_SIZE"], pjx["BUFFER_BATCH_SIZE"], pjx["LR"]) == (
        config.buffer_size, config.batch_size, config.lr)
    assert (pjx["EPSILON_START"], pjx["EPSILON_FINISH"]) == (config.eps_start, config.eps_end)
    assert pjx["EPSILON_ANNEAL_TIME"] == config.exploration_steps == 10_000  # half the steps
    assert (pjx["TARGET_UPDATE_INTERVAL"], pjx["TAU"]) == (config.target_update_every, 1.0)
    assert (pjx["GAMMA"], pjx["LR_LINEAR_DECAY"]) == (config.gamma, False)
    assert update_steps(pjx["LEARNING_STARTS"], pjx["TRAINING_INTERVAL"], config.steps) == \
        npvdqn_update_steps(config)


def test_the_peers_refuse_a_config_they_cannot_match():
    with pytest.raises(ConfigError, match="algo"):
        sb3_kwargs(Config(algo="npv"), seed=0)
    with pytest.raises(ConfigError, match="double_q"):
        sb3_kwargs(Config(algo="dqn", double_q=True), seed=0)
    with pytest.raises(ConfigError, match="hidden"):
        purejaxrl_config(Config(algo="dqn", hidden=(64, 64)))


def test_sb3_is_built_with_the_matched_settings_and_one_torch_thread(monkeypatch):
    # Stand-ins for torch and SB3 (too large for CI) record what time_sb3 gives them.
    calls = {}
    torch = types.ModuleType("torch")
    torch.set_num_threads = lambda n: calls.setdefault("threads", n)
    torch.nn = types.SimpleNamespace(ReLU="torch.nn.ReLU")

    class DQN:
        def __init__(self, env, **kwargs):
            calls["env"], calls["kwargs"] = env.spec.id, kwargs

        def learn(self, total_timesteps):
            calls["steps"] = total_timesteps

    monkeypatch.setitem(sys.modules, "torch", torch)
    monkeypatch.setitem(sys.modules, "stable_baselines3", types.SimpleNamespace(DQN=DQN))
    config = timed_config("issue", "cartpole", "dqn", 1, 2_000)
    result = time_sb3(config, repeats=1)
    assert (calls["threads"], calls["env"], calls["steps"]) == (1, "CartPole-v1", 2_000)
    expected = sb3_kwargs(config, seed=0)
    expected["policy_kwargs"] = {"net_arch": [120, 84], "activation_fn": "torch.nn.ReLU"}
    assert calls["kwargs"] == expected
    assert result["torch_threads"] == 1 and result["sps"] > 0


def test_evaluations_off_change_nothing_else():
    # The timed runs evaluate once, one episode per seed; training must be the same as with
    # the default evaluations (they draw from their own keys).
    timed = timed_config("issue", "cartpole", "npv", 2, 1_200)
    timed = dataclasses.replace(timed, learning_starts=200)
    default = dataclasses.replace(timed, eval_every=300, eval_episodes=10)
    assert (timed.num_evals, timed.eval_episodes) == (1, 1)
    out_timed, _ = make_runner(timed).run()
    out_default, _ = make_runner(default).run()
    for name in ("steps", "metrics", "final"):
        a, b = (jax.tree.map(lambda x: jax.random.key_data(x) if jax.dtypes.issubdtype(
            x.dtype, jax.dtypes.prng_key) else x, getattr(out, name))
            for out in (out_timed, out_default))
        jax.tree.map(np.testing.assert_array_equal, a, b)


def test_a_share_above_the_peak_is_flagged_broken():
    assert share_of_peak(30.0, 50.0) == {"flops_fraction": 0.6, "share_valid": True}
    assert share_of_peak(50.0, 50.0)["share_valid"]  # exactly the peak is possible
    broken = share_of_peak(63.0, 50.0)  # 126%: what a mismeasured peak gave
    assert broken == {"flops_fraction": 1.26, "share_valid": False}
    assert format_share(0.6) == "60%"
    assert format_share(1.26, valid=False) == "BROKEN (126% > 100%)"
    assert format_share(None) == "-"


def test_the_round_table_names_a_broken_share_and_prints_no_percentage_for_it():
    row = {"settings": "issue", "env": "cartpole", "variant": "npv", "seeds": 10,
           "workers": 1, "sps": 8_000.0, "sps_min": 7_900.0, "sps_max": 8_100.0,
           "compile_seconds": 3.0, "gflops": 63.0, "flops_fraction": 1.26, "share_valid": False}
    summary = {"steps": 20_000, "repeats": 3, "cpu_count": 2, "load_before": [0.1],
               "load_after": [0.2], "evaluations": "-", "peaks": [], "rows": [row],
               "purejaxrl": [], "sb3": None, "sb3_status": "not asked",
               "broken_shares": ["issue cartpole npv 10 seeds 1 procs"], "ratios": {}}
    table = round_table(summary)
    assert "| BROKEN (126% > 100%) |" in table
    assert "BROKEN MEASUREMENT: 1 row(s)" in table and "| 126% |" not in table


def reference_row(settings, seeds, threads, sps, best):
    return {"settings": settings, "seeds": seeds, "threads": threads, "sps": sps, "best": best}


def test_same_round_ratios_divide_this_rounds_rows_by_purejaxrls_faster_setting():
    def row(variant, seeds, workers, sps, settings="issue"):
        return {"settings": settings, "env": "cartpole", "variant": variant, "seeds": seeds,
                "workers": workers, "sps": sps}

    rows = [row("dqn", 1, 1, 12_000.0), row("npv", 1, 1, 6_000.0),
            row("npv-shared", 1, 1, 11_400.0), row("npv-shared", 10, 1, 99_000.0),
            row("dqn", 10, 1, 15_000.0), row("npv", 10, 2, 30_000.0),
            row("dqn", 1, 1, 40_000.0, "study")]
    reference = [reference_row("issue", 1, "one", 10_000.0, True),
                 reference_row("issue", 1, "default", 8_000.0, False),
                 reference_row("issue", 10, "one", 12_000.0, True),
                 reference_row("study", 1, "default", 50_000.0, True)]
    # 12,000 / 10,000 (not / 8,000: the slower setting) = 1.2; 15,000 / 12,000 = 1.25;
    # 6,000 / 12,000 = 0.5; NPV-shared 1 seed (not its 10 seeds) 11,400 / 12,000 = 0.95;
    # 30,000 (2 processes) / 12,000 = 2.5; 12,000 / 500 = 24;
    # 30,000 / 500 = 60; study: 40,000 / 50,000 = 0.8.
    assert same_round_ratios(rows, reference, {"sps": 500.0}, processes=2) == {
        "dqn_1seed / purejaxrl_1seed": 1.2, "dqn_10seeds_1process / purejaxrl_10seeds": 1.25,
        "npv_1seed / dqn_1seed": 0.5, "npv-shared_1seed / dqn_1seed": 0.95,
        "npv_10seeds_workers / purejaxrl_10seeds": 2.5, "dqn_1seed / sb3": 24.0,
        "npv_10seeds_workers / sb3": 60.0,
        "study dqn_1seed / purejaxrl_1seed": 0.8}
    # Without PureJaxRL and SB3 only the ratios to DQN are left.
    assert same_round_ratios(rows, [], None, processes=2) == {
        "npv_1seed / dqn_1seed": 0.5, "npv-shared_1seed / dqn_1seed": 0.95}


def test_summarise_rounds_gives_each_ratio_and_row_its_median_min_and_max():
    def one(sps, ratio, valid=True):
        row = {"settings": "issue", "env": "cartpole", "variant": "dqn", "seeds": 1,
               "workers": 1, "sps": sps, "flops_fraction": sps / 20_000, "share_valid": valid}
        return {"rows": [row], "purejaxrl": [reference_row("issue", 1, "one", 9_000.0, True)],
                "sb3": None, "ratios": {"dqn_1seed / purejaxrl_1seed": ratio},
                "peaks": [{"bed": "cartpole", "batch": 32, "processes": 1, "gflops": 50.0}],
                "broken_shares": [] if valid else ["issue cartpole dqn 1 seeds 1 procs"]}

    summary = summarise_rounds([one(10_000.0, 1.1), one(12_000.0, 1.3), one(11_000.0, 0.9,
                                                                            valid=False)])
    assert summary["rounds"] == 3
    assert summary["ratios"]["dqn_1seed / purejaxrl_1seed"] == {
        "median": 1.1, "min": 0.9, "max": 1.3, "values": [1.1, 1.3, 0.9]}
    (row,) = summary["rows"]
    assert (row["sps"]["median"], row["sps"]["min"], row["sps"]["max"]) == (
        11_000.0, 10_000.0, 12_000.0)
    assert row["flops_fraction"] == 0.55 and not row["share_valid"]  # one round was broken
    assert summary["purejaxrl"][0]["sps"]["median"] == 9_000.0
    assert summary["broken_shares"] == ["issue cartpole dqn 1 seeds 1 procs"]


def test_the_family_rows_have_the_heads_they_name():
    heads = {name: Config(env="gridworld", **fields).num_horizons
             for name, fields in FAMILY.items() if name.startswith("H=")}
    assert heads == {f"H={h} {layout}": h for h in (1, 2, 3, 5)
                     for layout in ("separate", "shared")}


def test_a_distributional_rows_flops_count_its_atoms_or_quantiles():
    # Gridworld (4 inputs, 4 actions), hidden 120, 84, two separate heads. C51's last layer
    # has 4·51 = 204 outputs: 2·(4·120 + 120·84 + 84·204) = 2·27,696 = 55,392 per head,
    # 110,784 for two; QR-DQN's 51 quantiles the same; scalar heads 2·(480 + 10,080 + 336)
    # = 21,792 per head, 43,584 for two.
    for name, act in (("npv c51", 110_784), ("npv qr", 110_784), ("npv dueling", 43_584),
                      ("npv rainbow", 110_784)):
        config = Config(env="gridworld", **FAMILY[name])
        assert step_flops(config, 4, 4)[0] == act, name


@pytest.mark.parametrize(("argv", "field"), [
    (["--purejaxrl", "/no/such/dqn.py"], "purejaxrl"),
    (["--purejaxrl-python", "/no/such/python"], "purejaxrl_python"),
    (["--rounds", "0"], "rounds"),
    (["--repeats", "0"], "repeats"),
    (["--steps", "1000"], "steps"),
    (["--steps", "20005"], "steps"),
    (["--workers", "-1"], "workers"),
])
def test_bad_input_is_one_line_and_exit_code_2(argv, field, capsys):
    assert main(["bench", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"npvdqn: error: invalid {field}=")


def test_a_missing_purejaxrl_python_is_named(tmp_path, capsys):
    script = tmp_path / "dqn.py"
    script.write_text("")
    assert main(["bench", "--purejaxrl", str(script), "--purejaxrl-python",
                 str(tmp_path / "python")]) == 2
    assert "no such executable" in capsys.readouterr().err


def test_the_purejaxrl_child_starts_without_this_processs_one_thread_flag(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", f"--xla_dump_to=/tmp/x {ONE_THREAD_XLA_FLAGS}")
    assert _child_env("default")["XLA_FLAGS"] == "--xla_dump_to=/tmp/x"


def test_the_purejaxrl_child_imports_nothing_of_npvdqn():
    # It runs under a Python that may not have npvdqn (gymnax 1.x's venv): standard library
    # and JAX only; runners/threads.py is loaded by its path.
    tree = ast.parse(Path(purejaxrl_child.__file__).read_text())
    imported = {alias.name.split(".")[0] for node in ast.walk(tree)
                if isinstance(node, ast.Import) for alias in node.names}
    imported |= {node.module.split(".")[0] for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom)}
    assert "npvdqn" not in imported
    assert purejaxrl_child.THREADS.is_file()


def test_unpacking_errors_say_how_many_values_the_script_expects():
    def error(code):
        try:
            exec(code, {})
        except ValueError as caught:
            return caught

    assert unpack_mismatch(error("a, b, c = (1, 2)")) == 3  # not enough values
    assert unpack_mismatch(error("a, b = (1, 2, 3)")) == 2  # too many values
    assert unpack_mismatch(ValueError("something else")) is None


# Stand-ins for a copy of PureJaxRL's dqn.py (not its code): make_train(config) -> train(rng)
# stepping gymnax's CartPole with the step of one gymnax generation or the other.
FAKE_DQN = """
import jax
import gymnax

def make_train(config):
    env, params = gymnax.make(config["ENV_NAME"])

    def train(rng):
        obs, state = env.reset(rng, params)

        def step(carry, key):
            obs, state = carry
            {unpack} = env.step(key, state, 0, params)
            return (obs, state), reward

        return jax.lax.scan(step, (obs, state), jax.random.split(rng, config["TOTAL_TIMESTEPS"]))

    return train
"""
FIVE = "obs, state, reward, done, info"
SIX = "obs, state, reward, terminated, truncated, info"


def gymnax_step_values() -> int:
    import gymnax

    return step_values(gymnax)


@needs_gymnax
@pytest.mark.parametrize("threads", ["one", "default"])
def test_a_script_for_this_gymnax_is_timed_in_a_fresh_process(tmp_path, threads):
    script = tmp_path / "dqn.py"
    script.write_text(FAKE_DQN.replace("{unpack}", FIVE if gymnax_step_values() == 5 else SIX))
    config = timed_config("issue", "cartpole", "dqn", 1, 2_000)
    row = time_purejaxrl(str(script), config, seeds=2, threads=threads, repeats=2,
                         python=sys.executable)
    assert (row["seeds"], row["threads"]) == (2, threads)
    assert row["sps_min"] <= row["sps"] <= row["sps_max"] and row["sps"] > 0
    assert row["gymnax"] is not None


@needs_gymnax
def test_a_script_for_the_other_gymnax_is_one_line_before_anything_is_timed(tmp_path, capsys):
    script = tmp_path / "dqn.py"
    five = gymnax_step_values() == 5
    script.write_text(FAKE_DQN.replace("{unpack}", SIX if five else FIVE))
    assert main(["bench", "--quick", "--purejaxrl", str(script)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # the script is traced first: no row was timed
    err = captured.err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith(f"npvdqn: error: invalid purejaxrl_python={sys.executable!r}: ")
    assert f"unpacks {6 if five else 5} values" in err
    assert ("needs gymnax >= 1.0" if five else "needs gymnax 0.0.x") in err
    assert "--purejaxrl-python V/bin/python" in err


def test_a_python_without_the_scripts_packages_is_named(tmp_path):
    script = tmp_path / "dqn.py"
    script.write_text("import flashbax_that_is_not_installed\n")
    with pytest.raises(ConfigError, match="needs JAX, gymnax, flashbax and chex"):
        time_purejaxrl(str(script), Config(algo="dqn"), seeds=1, threads="default", repeats=1,
                       python=sys.executable)


def test_quick_json_has_the_keys(capsys):
    assert main(["bench", "--quick", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("npv_sps_10seeds", "dqn_sps_10seeds", "flops_fraction",
                "matmul_gflops_1process"):
        assert isinstance(result[key], float) and result[key] > 0, key
    assert result["sb3_sps"] is None  # --quick skips SB3, and says so, installed or not
    assert result["sb3_status"] == "not asked (--sb3-repeats 0)"
    assert result["sb3_settings"]["exploration_fraction"] == 0.5
    assert {(r["settings"], r["variant"]) for r in result["rows"]} == {
        ("issue", "dqn"), ("issue", "npv"), ("issue", "H=3 separate"), ("study", "dqn")}
    assert all(isinstance(r["share_valid"], bool) for r in result["rows"])
    assert {(p["batch"], p["processes"]) for p in result["peaks"]} == {(32, 1), (128, 1)}


def test_a_small_run_without_the_family_finds_its_rows(monkeypatch, capsys):
    # 10 seeds x 2,000 steps is below runners.parallel.AUTO_MIN_TOTAL_STEPS: every row trains
    # in one process, and the summary must look its rows up with that count (it once asked
    # for the two processes of a full-size run and found no row: a TypeError after the timing).
    # The rows' timings are stand-ins (real ones: test_quick_json_has_the_keys), so that the
    # table and the ratios can be checked by hand: steps/s = 1,000 x seeds / heads.
    from npvdqn.jobs.bench import rounds
    from npvdqn.runners.parallel import resolve_workers

    def time_project(config, *, repeats, workers):
        sps = 1_000.0 * config.seeds / config.num_horizons
        return {"sps": sps, "sps_min": sps, "sps_max": sps, "compile_seconds": 0.0,
                "workers": resolve_workers(workers, config.seeds, config.seeds * config.steps)}

    def matmul_peak(bed, hidden, *, batch, processes, repetitions, iterations):
        return {"bed": bed, "batch": batch, "processes": processes, "gflops": 100.0,
                "gflops_min": 100.0, "gflops_max": 100.0, "repetitions": repetitions}

    monkeypatch.setattr(rounds, "time_project", time_project)
    monkeypatch.setattr(rounds, "matmul_peak", matmul_peak)
    argv = ["bench", "--steps", "2000", "--repeats", "1", "--sb3-repeats", "0", "--no-family",
            "--no-study", "--matmul-repeats", "1"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "SB3: not asked (--sb3-repeats 0)" in printed
    assert "| issue | gridworld | npv-shared | 10 | 1 |" in printed
    assert "| issue | cartpole | dqn | 10 | 2 |" not in printed  # no worker rows at this size
    assert "same-round ratio npv_1seed / dqn_1seed: 0.50" in printed
    assert "same-round ratio npv-shared_1seed / dqn_1seed: 0.50" in printed
