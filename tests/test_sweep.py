"""`npvdqn sweep`: the sweep file into trials, a real sweep on a local Ray instance, refusals."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pandas as pd
import pytest
from conftest import requires

from npvdqn.io.folders import RUN_FILES
from npvdqn.jobs.sweep import SweepError, read_sweep

TINY_BASE = """
[base]
env = "gridworld"
seeds = 2
steps = 1500
learning_starts = 500
eval_every = 500
eval_episodes = 2
grid_max_steps = 100
"""


def write(tmp_path, text: str, name: str = "sweep.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_grid_times_repeats_with_fresh_seeds(tmp_path):
    trials = read_sweep(write(tmp_path, TINY_BASE + """
        [grid]
        gamma_short = [0.7, 0.8]
        rule = ["paper", "intent"]
        hidden = [[64, 64]]
        [sweep]
        num_samples = 2
    """))
    assert len(trials) == 2 * 2 * 2
    assert len({t.name for t in trials}) == 8
    assert [(t.config.gamma_short, t.config.rule) for t in trials[:4]] == [
        ((0.7,), "paper"), ((0.7,), "intent"), ((0.8,), "paper"), ((0.8,), "intent")]
    assert all(t.config.hidden == (64, 64) and t.config.env == "gridworld" for t in trials)
    # Repeat 1 of the grid trains seeds 2, 3 (repeat 0: seeds 0, 1); its setting is the same.
    assert [t.config.seed for t in trials] == [0, 0, 0, 0, 2, 2, 2, 2]
    assert trials[0].setting == trials[4].setting == {
        "gamma_short": (0.7,), "rule": "paper", "hidden": (64, 64)}


def test_random_draws_are_in_range_and_fixed_by_the_seed(tmp_path):
    text = TINY_BASE + """
        [random]
        k = {low = 1.0, high = 3.0}
        lr = {low = 1e-5, high = 1e-3, log = true}
        target_update_every = {low = 100, high = 200}
        ambiguity = {values = ["range", "gap"]}
        [sweep]
        num_samples = 6
        seed = 3
    """
    trials = read_sweep(write(tmp_path, text))
    again = read_sweep(write(tmp_path, text, "again.toml"))
    assert [t.config for t in trials] == [t.config for t in again]
    assert len({t.config.k for t in trials}) == 6
    assert all(1.0 <= t.config.k <= 3.0 and 1e-5 <= t.config.lr <= 1e-3 for t in trials)
    assert all(isinstance(t.config.target_update_every, int)
               and 100 <= t.config.target_update_every <= 200 for t in trials)
    assert {t.config.ambiguity for t in trials} <= {"range", "gap"}
    assert {t.config.seed for t in trials} == {0}  # draws differ: the same seeds for each


BAD_FILES = {
    "unknown field": TINY_BASE + "[grid]\ngamma_shortt = [0.7]\n",
    "bad value": TINY_BASE + "[grid]\ngamma_short = [0.7, 0.995]\n",
    "wrong type": TINY_BASE.replace('"gridworld"', "3"),
    "bad toml": TINY_BASE + "[grid\n",
    "unknown section": TINY_BASE + "[grids]\ngamma_short = [0.7]\n",
    "bad random": TINY_BASE + "[random]\nk = {low = 3.0, high = 1.0}\n",
    "empty grid list": TINY_BASE + "[grid]\nrule = []\n",
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_read_sweep_names_the_bad_entry(tmp_path, case):
    with pytest.raises(SweepError):
        read_sweep(write(tmp_path, BAD_FILES[case]))


def test_bad_sweep_file_exits_2_in_one_line_before_ray_starts(tmp_path):
    """All bad files in one fresh interpreter: each exits 2 with one line, writes nothing,
    and Ray is never even imported."""
    paths = {case: str(write(tmp_path, text, f"{i}.toml"))
             for i, (case, text) in enumerate(sorted(BAD_FILES.items()))}
    out = tmp_path / "never"
    script = textwrap.dedent(f"""
        import contextlib, io, json, sys
        from npvdqn.cli import main
        codes = {{}}
        for case, path in {paths!r}.items():
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                codes[case] = [main(["sweep", path, "--out", {str(out)!r}]), err.getvalue()]
        print(json.dumps({{"codes": codes, "ray": "ray" in sys.modules}}))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    answer = json.loads(proc.stdout.strip().splitlines()[-1])
    for case, (code, err) in answer["codes"].items():
        assert code == 2, case
        assert err.startswith("npvdqn: error: invalid ") and err.count("\n") == 1, (case, err)
    assert not answer["ray"]
    assert not out.exists()


@requires("ray.tune", "sweep")
def test_real_sweep_on_local_ray(tmp_path):
    config = write(tmp_path, TINY_BASE + "[grid]\ngamma_short = [0.7, 0.8]\n")
    out = tmp_path / "sweep"
    proc = subprocess.run([sys.executable, "-m", "npvdqn.cli", "sweep", str(config),
                           "--out", str(out), "--max-concurrent", "2"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    trials = sorted((out / "trials").iterdir())
    assert [t.name for t in trials] == ["t000_gamma_short=0.7", "t001_gamma_short=0.8"]
    for trial, gamma_short in zip(trials, (0.7, 0.8), strict=True):
        assert {p.name for p in trial.iterdir()} == set(RUN_FILES)
        meta = json.loads((trial / "config.json").read_text())
        assert meta["config"]["gamma_short"] == [gamma_short] and meta["config"]["seeds"] == 2
        summary = json.loads((trial / "summary.json").read_text())
        assert len(summary["final_eval_return_per_seed"]) == 2
        assert set(pd.read_csv(trial / "episodes.csv")["seed"]) == {0, 1}
    table = pd.read_csv(out / "sweep.csv")
    assert len(table) == 2 and table["rank"].tolist() == [1, 2]
    assert sorted(table["gamma_short"]) == [0.7, 0.8]
    assert (table["seeds"] == 2).all()
    assert table["final_return"].is_monotonic_decreasing
    assert np.isfinite(table[["ci_low", "ci_high"]]).all().all()
    assert ((table["ci_low"] <= table["final_return"])
            & (table["final_return"] <= table["ci_high"])).all()
    for trial in trials:  # the ranking is the trials' own summaries
        per_seed = json.loads((trial / "summary.json").read_text())["final_eval_return_per_seed"]
        row = table[table["trials"] == trial.name]
        assert row["final_return"].item() == pytest.approx(np.mean(per_seed))
    assert "| rank | gamma_short |" in (out / "sweep.md").read_text()
    assert "| rank | gamma_short |" in proc.stdout
