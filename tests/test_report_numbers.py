"""The committed study reports keep every number of theirs when their writer changes wording:
each table of the report as it stood before issue 33's rewrite (tests/data/) is a table of the
report now, number for number and in order, and every number of the old answer paragraph is
in the new one. New tables (the leave-one-environment-out table) may come in between."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NUMBER = re.compile(r"-?\d[\d,]*(?:\.\d+)?")


def tables(text: str) -> list[list[str]]:
    """The numbers of each Markdown table of `text`, in order."""
    found, current = [], None
    for line in text.splitlines():
        if line.startswith("|"):
            current = [] if current is None else current
            current += NUMBER.findall(line)
        elif current is not None:
            found.append(current)
            current = None
    return found + ([current] if current is not None else [])


def answer(text: str) -> list[str]:
    return NUMBER.findall(next(p for p in text.split("\n\n") if p.startswith("**The answer")))


def test_tables_are_found_with_their_numbers():
    text = "intro 1.5\n\n| a | 2 |\n|---|\n| x | -0.25 [0.1, 3] |\n\nafter\n| 7 |\n"
    assert tables(text) == [["2", "-0.25", "0.1", "3"], ["7"]]


@pytest.mark.parametrize("name", ["study", "study2"])
def test_every_number_of_the_old_report_stays(name):
    old = (ROOT / "tests" / "data" / f"{name}_report_before_33.md").read_text()
    new = (ROOT / "results" / name / "report.md").read_text()
    remaining = iter(tables(new))
    for i, numbers in enumerate(tables(old)):
        assert any(numbers == candidate for candidate in remaining), (
            f"results/{name}/report.md: the old report's table {i + 1} is not found, number "
            "for number, after the tables matched before it")
    new_answer = answer(new)
    assert all(new_answer.count(n) >= answer(old).count(n) for n in answer(old))
