"""benchmarks/time_to_target.py's pure part: first crossings on literal curves, a run's
outcome over its seeds, the faster process, the summary over rounds, the record an earlier
call left (read back, refused when damaged or of other settings), and bad options."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "time_to_target.py"
SPEC = importlib.util.spec_from_file_location("time_to_target", PATH)
ttt = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(ttt)

# (seconds since the process started, env steps, mean greedy return) per evaluation
RISES = [(10.0, 1000, 20.0), (12.5, 2000, 474.9), (15.0, 3000, 475.0), (17.5, 4000, 500.0)]
FALLS = [(10.0, 1000, 480.0), (12.5, 2000, 100.0), (15.0, 3000, 500.0)]
NEVER = [(11.0, 1000, 9.0), (13.0, 2000, 474.0)]


def test_first_crossing_is_the_first_evaluation_at_or_above_the_target():
    assert ttt.first_crossing(RISES, 475.0) == (15.0, 3000)  # 474.9 < 475 <= 475.0
    assert ttt.first_crossing(FALLS, 475.0) == (10.0, 1000)  # a later fall does not undo it
    assert ttt.first_crossing(NEVER, 475.0) is None
    assert ttt.first_crossing([], 475.0) is None
    assert ttt.first_crossing([(3.0, 500, -99.5)], -100.0) == (3.0, 500)  # Acrobot: -99.5 >= -100


def test_run_outcome_is_its_last_seed_to_reach_the_target():
    # seeds 0 and 1 reach at 15.0 s (3000 steps) and 10.0 s (1000 steps): the run at 15.0 s
    assert ttt.run_outcome({0: RISES, 1: FALLS}, 2, 475.0) == {
        "share": 1.0, "seconds": 15.0, "steps": 3000}
    # seed 2 never reaches it, seed 3 has no evaluation yet: 2 of 4, the run at 15.0 s
    assert ttt.run_outcome({0: RISES, 1: FALLS, 2: NEVER}, 4, 475.0) == {
        "share": 0.5, "seconds": 15.0, "steps": 3000}
    assert ttt.run_outcome({0: NEVER}, 1, 475.0) == {"share": 0.0, "seconds": None,
                                                      "steps": None}


def test_faster_prefers_more_seeds_then_fewer_seconds():
    one = {"share": 1.0, "seconds": 20.0, "total_seconds": 30.0, "variant": "one"}
    default = {"share": 1.0, "seconds": 18.0, "total_seconds": 40.0, "variant": "default"}
    fewer = {"share": 0.5, "seconds": 5.0, "total_seconds": 50.0, "variant": "workers"}
    assert ttt.faster([one, default, fewer])["variant"] == "default"
    none_a = {"share": 0.0, "seconds": None, "total_seconds": 30.0, "variant": "a"}
    none_b = {"share": 0.0, "seconds": None, "total_seconds": 25.0, "variant": "b"}
    assert ttt.faster([none_a, none_b])["variant"] == "b"


def test_summary_over_rounds():
    kept = [{"share": 1.0, "seconds": s, "steps": n, "variant": v}
            for s, n, v in ((20.0, 3000, "one"), (18.0, 3000, "default"), (25.0, 4000, "one"))]
    kept.append({"share": 0.5, "seconds": None, "steps": None, "variant": "one"})
    row = ttt.summarise(kept)
    # seconds over the three rounds that reached it: median 20.0, min 18.0, max 25.0
    assert row["seconds"] == {"median": 20.0, "min": 18.0, "max": 25.0}
    assert row["steps"] == {"median": 3000, "min": 3000, "max": 4000}
    assert row["share"] == 1.0  # median of 1, 1, 1, 0.5
    assert (row["rounds"], row["rounds_reached"]) == (4, 3)
    assert ttt.summarise([kept[-1]])["seconds"] is None


@pytest.mark.parametrize("argv, says", [
    (["--rounds", "0"], "--rounds=0"),
    (["--envs", "Pong-v1"], "--envs='Pong-v1'"),
    (["--systems", "rllib"], "--systems='rllib'"),
    (["--seeds", "1,x"], "--seeds='1,x'"),
    (["--steps", "50000"], "--steps=50000"),
    (["--threads", "two"], "--threads='two'"),
    (["--rounds", "x"], "argument --rounds: invalid int value: 'x'"),
])
def test_bad_options_are_one_line_and_exit_2(argv, says, capsys, tmp_path):
    with pytest.raises(SystemExit) as stop:
        ttt.main([*argv, "--out", str(tmp_path / "t.md")])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"invalid {says}")


REQUEST = {"eval_episodes": 30, "target": None, "steps": None}


def test_the_record_of_an_earlier_call_is_read_back_or_refused(tmp_path):
    out = tmp_path / "t.md"
    assert ttt.recorded(out, REQUEST) == []  # no record yet
    process = {"round": 1, "env": "CartPole-v1", "system": "npvdqn-dqn", "seeds": 2,
               "variant": "one XLA thread", "total_seconds": 20.0,
               "curves": {0: RISES, 1: FALLS}}
    ttt.write_json(out, {"request": REQUEST, "processes": [process], "finished": False})
    [back] = ttt.recorded(out, REQUEST)
    assert ttt.key_of(back) == (1, "CartPole-v1", "npvdqn-dqn", 2, "one XLA thread")
    # JSON keys the seeds by strings: read back they are ints again, and the outcome the same
    assert ttt.run_outcome(back["curves"], 2, 475.0) == {"share": 1.0, "seconds": 15.0,
                                                         "steps": 3000}
    with pytest.raises(ttt.OptionError, match="other settings"):
        ttt.recorded(out, {**REQUEST, "steps": 40960})
    whole = out.with_suffix(".json").read_text()
    for damaged in (whole[: len(whole) // 2], json.dumps({"processes": [{"round": 1}]}), "[]"):
        out.with_suffix(".json").write_text(damaged)
        with pytest.raises(ttt.OptionError, match="is not a whole record"):
            ttt.recorded(out, REQUEST)


def test_a_damaged_record_is_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "t.md"
    out.with_suffix(".json").write_text('{"processes": [')
    with pytest.raises(SystemExit) as stop:
        ttt.main(["--out", str(out), "--purejaxql-python", "/nonexistent",
                  "--purejaxrl-python", "/nonexistent", "--sb3-python", "/nonexistent"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is not a whole record" in err
