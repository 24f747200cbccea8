"""`npvdqn bench --quick --json`: one JSON object with the documented keys (not the timings)."""

from __future__ import annotations

import json

from npvdqn.bench import FAMILY, step_flops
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
    assert "sb3_sps" in result and result["sb3_sps"] is None  # --quick skips SB3
    assert {r["variant"] for r in result["rows"]} == {"dqn", "npv", "H=3 separate"}


def test_the_family_rows_have_the_heads_they_name():
    heads = {name: Config(env="gridworld", **fields).num_horizons
             for name, fields in FAMILY.items() if name.startswith("H=")}
    assert heads == {f"H={h} {layout}": h for h in (1, 2, 3, 5)
                     for layout in ("separate", "shared")}
