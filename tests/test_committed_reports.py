"""Every committed report is what its committed files give: `npvdqn report` run on a copy of
the folder writes the same report.md, byte for byte.

When this fails, the report code (or a run file) changed after the report was made: rebuild
it with `npvdqn report --out results/NAME` (paper, study, study2) and commit the new report.md
with the change that caused it. Only report.md is compared: the figures are PNGs whose bytes
may differ between matplotlib and FreeType builds that draw the same picture.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from npvdqn.cli import main

RESULTS = Path(__file__).resolve().parents[1] / "results"
REPORTS = ["paper", "study", "study2"]  # every folder under results/ that holds a report.md


def test_every_committed_report_is_listed():
    assert sorted(p.parent.name for p in RESULTS.glob("*/report.md")) == sorted(REPORTS)


@pytest.mark.parametrize("name", REPORTS)
def test_a_committed_report_is_rebuilt_byte_for_byte(name, tmp_path, capsys):
    copy = tmp_path / name
    shutil.copytree(RESULTS / name, copy)
    (copy / "report.md").unlink()
    assert main(["report", "--out", str(copy)]) == 0
    rebuilt = (copy / "report.md").read_bytes()
    committed = (RESULTS / name / "report.md").read_bytes()
    assert rebuilt == committed, (
        f"results/{name}/report.md is not what its files give now: rebuild it with "
        f"`npvdqn report --out results/{name}` and commit it")
