"""The reports' Markdown pieces: numbers, intervals, p-values and tables, written one way."""

from __future__ import annotations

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
