"""The reports' Markdown pieces: numbers, intervals, p-values and tables, written one way, and
the report file itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from npvdqn.analysis.stats import Interval


def number(x: float | None, digits: int = 2) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def interval(i: Interval, digits: int = 2) -> str:
    return f"{number(i.estimate, digits)} [{number(i.low, digits)}, {number(i.high, digits)}]"


def p_value(p: float) -> str:
    return "—" if not np.isfinite(p) else ("< 0.001" if p < 0.001 else f"{p:.3f}")


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(row) + " |" for row in rows), ""]


REPORT = "report.md"


def write_report_file(out: Path, text: str) -> Path:
    """OUT/report.md, through a temporary sibling and a rename (a kill mid-write keeps the
    previous report whole)."""
    path = Path(out) / REPORT
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path
