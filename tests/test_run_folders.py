"""Damaged run folders: every reader (read_run, report, plot) refuses them in one line naming
the file, instead of reading half of it."""

from __future__ import annotations

import json
import shutil

import pytest

import npvdqn
from npvdqn.cli import main
from npvdqn.errors import RunFolderError
from npvdqn.jobs.sweep import Trial, ranking


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    """A quick reproduction of the CartPole experiment (2 runs of 2 seeds)."""
    out = tmp_path_factory.mktemp("paper")
    assert main(["reproduce", "--out", str(out), "--quick", "--only", "cartpole"]) == 0
    return out


def cut_in_half(path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


@pytest.mark.parametrize("command", ["report", "plot"])
def test_a_cut_episodes_csv_stops_report_and_plot_in_one_line(reproduction, tmp_path, capsys,
                                                              command):
    copy = tmp_path / "paper"
    shutil.copytree(reproduction, copy)
    report = (copy / "report.md").read_bytes()
    cut_in_half(copy / "cartpole" / "npv" / "episodes.csv")
    capsys.readouterr()
    assert main([command, "--out", str(copy)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "episodes.csv is damaged or incomplete" in err
    assert str(copy / "cartpole" / "npv") in err
    assert (copy / "report.md").read_bytes() == report


def test_reproduce_trains_a_damaged_run_again(reproduction, tmp_path, capsys):
    copy = tmp_path / "paper"
    shutil.copytree(reproduction, copy)
    cut_in_half(copy / "cartpole" / "npv" / "episodes.csv")
    capsys.readouterr()
    assert main(["reproduce", "--out", str(copy), "--quick", "--only", "cartpole"]) == 0
    out = capsys.readouterr().out
    assert "skipping cartpole/dqn" in out and "training again: invalid run=" in out
    assert (npvdqn.read_run(copy / "cartpole" / "npv").episodes
            .equals(npvdqn.read_run(reproduction / "cartpole" / "npv").episodes))


def damage_a_cell(path) -> None:
    """One digit changed: the same rows and columns, another number."""
    text = path.read_text()
    at = next(i for i in range(len(text) - 1, 0, -1) if text[i].isdigit())
    path.write_text(text[:at] + str((int(text[at]) + 1) % 10) + text[at + 1:])


@pytest.mark.parametrize(("name", "damage"), [
    ("episodes.csv", cut_in_half), ("evals.csv", cut_in_half), ("train_log.csv", cut_in_half),
    ("evals.csv", damage_a_cell), ("config.json", cut_in_half), ("summary.json", cut_in_half),
])
def test_read_run_refuses_a_damaged_file_naming_it(reproduction, tmp_path, name, damage):
    run = tmp_path / "run"
    shutil.copytree(reproduction / "cartpole" / "dqn", run)
    assert len(npvdqn.read_run(run).evals) == 2 * 2 * 2  # seeds x evaluations x episodes
    damage(run / name)
    with pytest.raises(RunFolderError, match=f"{name} is damaged or incomplete"):
        npvdqn.read_run(run)


@pytest.mark.parametrize("name", ["episodes.csv", "evals.csv", "train_log.csv"])
def test_a_folder_written_before_checksums_is_checked_against_its_config(reproduction,
                                                                        tmp_path, name):
    """Without the row counts and checksums in summary.json (older run folders), the rows are
    checked against the seeds, evaluations and episodes that config.json and summary.json
    imply."""
    run = tmp_path / "run"
    shutil.copytree(reproduction / "cartpole" / "npv", run)
    summary = json.loads((run / "summary.json").read_text())
    del summary["files"]
    (run / "summary.json").write_text(json.dumps(summary))
    npvdqn.read_run(run)
    lines = (run / name).read_text().splitlines(keepends=True)
    (run / name).write_text("".join(lines[:-1]))  # the last row lost, the file still parses
    with pytest.raises(RunFolderError, match=f"{name} is damaged or incomplete"):
        npvdqn.read_run(run)


def test_not_a_run_folder_says_so(tmp_path):
    with pytest.raises(RunFolderError, match="not a run folder"):
        npvdqn.read_run(tmp_path)


def test_the_sweep_ranking_refuses_a_damaged_trial(reproduction, tmp_path):
    trial = tmp_path / "trials" / "t0"
    shutil.copytree(reproduction / "cartpole" / "dqn", trial)
    point = Trial("t0", {"lr": 1e-4}, 0, npvdqn.read_run(trial).config)
    assert ranking([point], tmp_path)["seeds"].tolist() == [2]
    cut_in_half(trial / "train_log.csv")
    with pytest.raises(RunFolderError, match="train_log.csv is damaged or incomplete"):
        ranking([point], tmp_path)


def test_config_changes_name_each_field_that_differs_seeds_first():
    """The rule by which a resumed job takes a run as its own and a report takes a study's
    cell: equal configs, no changes; else one phrase a field, seeds first."""
    from npvdqn.config import Config
    from npvdqn.io.folders import config_changes

    assert config_changes(Config(), Config(), asker="the spec") == []
    assert config_changes(Config(lr=0.001, seeds=3), Config(), asker="the spec") == [
        "it has 3 seeds, the spec asks 10", "its lr is 0.001, the spec asks 0.0001"]


def test_a_finished_run_of_other_settings_is_refused_naming_the_field():
    """A resumed job (study, reproduce) meets a committed cell trained with other settings."""
    import dataclasses
    from pathlib import Path

    from npvdqn.config import ConfigError
    from npvdqn.io.folders import holds_this_run, read_config

    cell = Path(__file__).resolve().parents[1] / "results" / "study" / "runs" / "catch" / "npv"
    config = read_config(cell)
    assert holds_this_run(cell, config, overwrite=False, whose="the preset")
    with pytest.raises(ConfigError, match=r"holds a run with other settings than the preset "
                                          r"\(its gamma is 0.99, the preset asks 0.9\)"):
        holds_this_run(cell, dataclasses.replace(config, gamma=0.9), overwrite=False,
                       whose="the preset")
