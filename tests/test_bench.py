"""`npvdqn bench`: the FLOP count, the JSON keys of `--quick --json` (not the timings), and a
small full run, whose rows and summary look-ups must agree on the processes."""

from __future__ import annotations

import json

from npvdqn.bench import FAMILY, same_round_ratios, step_flops
from npvdqn.cli import main
from npvdqn.config import Config


def test_step_flops_of_the_issue():
    # DQN, CartPole, MLP (120, 84), batch 32: 2·(4·120 + 120·84 + 84·2) = 21,456 FLOPs per
    # forward on one observation; an update is 3 forwards on 32 (target, online, weight
    # gradients) plus the input gradients 2·32·(120·84 + 84·2): 2,737,104 in all.
    act, with_update = step_flops(Config(algo="dqn"), 4, 2)
    assert (act, with_update) == (21_456, 2_737_104)
    assert step_flops(Config(algo="npv"), 4, 2) == (2 * act, 2 * with_update)


def test_quick_json_has_the_keys(capsys):
    assert main(["bench", "--quick", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("npv_sps_10seeds", "dqn_sps_10seeds", "flops_fraction"):
        assert isinstance(result[key], float) and result[key] > 0, key
    assert result["sb3_sps"] is None  # --quick skips SB3, and says so, installed or not
    assert result["sb3_status"] == "not asked (--sb3-repeats 0)"
    assert {r["variant"] for r in result["rows"]} == {"dqn", "npv", "H=3 separate"}


def test_the_family_rows_have_the_heads_they_name():
    heads = {name: Config(env="gridworld", **fields).num_horizons
             for name, fields in FAMILY.items() if name.startswith("H=")}
    assert heads == {f"H={h} {layout}": h for h in (1, 2, 3, 5)
                     for layout in ("separate", "shared")}


def test_same_round_ratios_divide_this_rounds_rows():
    def row(variant, seeds, workers, sps):
        return {"env": "cartpole", "variant": variant, "seeds": seeds, "workers": workers,
                "sps": sps}

    rows = [row("dqn", 1, 1, 12_000.0), row("npv", 1, 1, 6_000.0),
            row("npv", 10, 1, 10_000.0), row("npv", 10, 2, 30_000.0)]
    reference = [{"seeds": 1, "sps": 10_000.0}, {"seeds": 10, "sps": 12_000.0}]
    # 12,000 / 10,000 = 1.2; 6,000 / 12,000 = 0.5; 30,000 (2 processes) / 12,000 = 2.5;
    # 30,000 / 500 = 60.
    assert same_round_ratios(rows, reference, 500.0, processes=2) == {
        "dqn_1seed / purejaxrl_1seed": 1.2, "npv_1seed / dqn_1seed": 0.5,
        "npv_10seeds_workers / purejaxrl_10seeds": 2.5, "npv_10seeds_workers / sb3": 60.0}
    # Without PureJaxRL and SB3 only NPV / DQN is left; on one core, 10 seeds in 1 process.
    assert same_round_ratios(rows, [], None, processes=1) == {"npv_1seed / dqn_1seed": 0.5}


def test_a_small_run_without_the_family_finds_its_rows(capsys):
    # 10 seeds x 2,000 steps is below runners.parallel.AUTO_MIN_TOTAL_STEPS: every row trains
    # in one process, and the summary must look its rows up with that count (it once asked
    # for the two processes of a full-size run and found no row: a TypeError after the timing).
    argv = ["bench", "--steps", "2000", "--repeats", "1", "--sb3-repeats", "0", "--no-family"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "SB3: not asked (--sb3-repeats 0)" in printed
    assert "| gridworld | npv-shared | 10 | 1 |" in printed
    assert "same-round ratio npv_1seed / dqn_1seed:" in printed
