"""The quick reproduction end to end through the CLI: runs, figures, report, resumption."""

import json
import re
import time

import matplotlib.image
import pytest

import npvdqn.jobs.reproduce as reproducing
from npvdqn.cli import main
from npvdqn.experiments.presets import EXPERIMENTS, quick, read_experiments

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CLAIM_ROWS = ("| 1 |", "| 1 (time limit as termination) |", "| 2 (primary) |",
              "| 2 (90% plateau) |", "| 2 (95% plateau, 5-episode mean) |",
              "| 2 (95% plateau, seed-mean curve) |",
              "| 2 (95% optimum, the paper's literal line) |", "| 3 (at 15, claimed: behind) |",
              "| 3 (before) |", "| 3 (after) |", "| 4 |", "| 5 |")


@pytest.fixture(scope="module")
def quick_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["reproduce", "--out", str(out), "--quick"]) == 0
    return out


def test_every_run_folder_is_written_with_the_quick_settings(quick_out):
    found = read_experiments(quick_out)
    assert set(found) == set(EXPERIMENTS)
    for name, experiment in EXPERIMENTS.items():
        assert set(found[name]) == set(experiment.runs)
        for run, config in experiment.runs.items():
            assert found[name][run].config == quick(config)
    manifest = json.loads((quick_out / "reproduce.json").read_text())
    assert manifest["quick"] is True and manifest["last_call"]["wall_seconds"] > 0


def test_figures_are_valid_pngs(quick_out):
    figures = sorted((quick_out / "figures").glob("*.png"))
    names = {p.name for p in figures}
    assert {"fig4_cartpole_returns.png", "fig4_cartpole-literal_returns.png",
            "fig5_gridworld_episodes_1-15.png", "fig6_gridworld_episodes_15-50.png"} <= names
    for name in EXPERIMENTS:
        assert {f"{name}_greedy_eval.png", f"{name}_target_variance.png",
                f"{name}_short_selection.png"} <= names
    for path in figures:
        assert path.read_bytes()[:8] == PNG_MAGIC
        height, width = matplotlib.image.imread(path).shape[:2]
        assert height > 0 and width > 0


def test_report_has_quick_banner_every_claim_and_links(quick_out):
    text = (quick_out / "report.md").read_text()
    assert text.splitlines()[0] == (
        "QUICK RUN — 2 seeds, 4000 steps: the verdicts below mean nothing")
    for row in CLAIM_ROWS:
        assert any(line.startswith(row) for line in text.splitlines()), row
    assert "## Selector diagnostic" in text
    assert "The verdict rules, in full:" in text and "Holm" in text
    assert "### Propositions: where they fail, and when they hold" in text
    assert "A minimal counterexample" in text
    assert "(figures/fig4_cartpole_returns.png)" in text
    assert re.search(r"\bnan\b", text, flags=re.IGNORECASE) is None


def test_second_call_skips_finished_runs(quick_out, capsys, monkeypatch):
    """... and records the commit as it was before the call wrote its own files."""
    before = (quick_out / "reproduce.json").read_bytes()

    def provenance():  # as git_commit sees a checkout that holds OUT
        written = (quick_out / "reproduce.json").read_bytes() != before
        return {"git_commit": "abc" + ("+dirty" if written else "")}

    monkeypatch.setattr(reproducing, "provenance", provenance)
    capsys.readouterr()
    start = time.perf_counter()
    assert main(["reproduce", "--out", str(quick_out), "--quick"]) == 0
    elapsed = time.perf_counter() - start
    printed = capsys.readouterr().out
    total_runs = sum(len(e.runs) for e in EXPERIMENTS.values())
    assert printed.count("already done") == total_runs
    assert "training " not in printed
    assert elapsed < 30  # plotting and the report only
    assert json.loads((quick_out / "reproduce.json").read_text())["git_commit"] == "abc"


def test_plot_and_report_rebuild_from_disk(quick_out):
    (quick_out / "report.md").unlink()
    for path in (quick_out / "figures").glob("*.png"):
        path.unlink()
    assert main(["plot", "--out", str(quick_out)]) == 0
    assert (quick_out / "figures" / "fig4_cartpole_returns.png").is_file()
    assert main(["report", "--out", str(quick_out)]) == 0
    assert (quick_out / "report.md").read_text().startswith("QUICK RUN")


def test_full_run_into_quick_folder_is_refused(quick_out, capsys):
    assert main(["reproduce", "--out", str(quick_out)]) == 2
    message = capsys.readouterr().err.strip()
    assert "quick" in message and "--overwrite" in message and "\n" not in message


def test_unknown_only_name_exits_2_with_one_line(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--quick", "--only", "atari"]) == 2
    message = capsys.readouterr().err.strip()
    assert "\n" not in message and "'atari'" in message
    assert all(name in message for name in EXPERIMENTS)
    assert not (tmp_path / "x").exists()


def test_plot_of_empty_folder_exits_2(tmp_path, capsys):
    assert main(["plot", "--out", str(tmp_path)]) == 2
    assert "no finished preset runs" in capsys.readouterr().err
