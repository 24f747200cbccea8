"""The divergence policy's test: the first non-finite (or, asked, implausibly large) loss, Q
or TD-target variance of a run, which summary.json records and `on_divergence` acts on."""

from __future__ import annotations

import numpy as np

from npvdqn.config import Config
from npvdqn.io.tables import MetricColumn, head_names

LARGE_Q = 1e6
"""|Q-mean| above which summary.json flags a run (`large_values`) although it stays finite:
no built-in bed can earn a value that large, even undiscounted (CartPole: at most 500; the
gridworld: at least -6·√2 per step for at most 1,000 steps, about -8,500)."""


LARGE_LOSS = LARGE_Q**2
"""The same bound for the TD loss and the TD-target variance (squared units)."""


WATCHED = ("loss", "q_mean", "target_var")
"""The metrics checked for divergence (HEAD_METRICS, [S, T, H]), in the order a tie at one
step is reported."""


LARGE_LIMITS = {"q_mean": LARGE_Q, "loss": LARGE_LOSS, "target_var": LARGE_LOSS}
"""Each watched metric's bound for `large_values` (summary.json's `large_value_limits`)."""


def first_bad_value(config: Config, metrics, *, first_step: int = 0,
                    large: bool = False) -> dict | None:
    """The earliest step (then seed) that updated with a non-finite metric of WATCHED (or,
    with `large`, a finite one beyond LARGE_Q or LARGE_LOSS), as {seed, step, metric,
    value}; None if there is none. `metrics` holds steps `first_step + 1 …` of every seed."""
    updated = np.asarray(metrics.updated, bool)[..., None]  # [S, T, 1]
    found = None
    for name in WATCHED:
        values = np.asarray(getattr(metrics, name), np.float64)  # [S, T, H]
        limit = LARGE_LIMITS[name]
        with np.errstate(invalid="ignore"):
            bad = (np.abs(values) > limit) & np.isfinite(values) if large else ~np.isfinite(values)
        hits = np.argwhere(bad & updated)  # rows (seed, step, head)
        if not len(hits):
            continue
        s, t, h = hits[np.lexsort((hits[:, 2], hits[:, 0], hits[:, 1]))[0]]
        if found is None or (t, s) < found[0]:
            found = (t, s), {"seed": config.seed_list[s], "step": first_step + int(t) + 1,
                             "metric": MetricColumn(name, head_names(config)[h], h).name,
                             "value": float(values[s, t, h])}
    return found[1] if found else None


def describe_bad_value(bad: dict) -> str:
    return f"seed {bad['seed']} at step {bad['step']:,}: {bad['metric']} = {bad['value']:.3g}"
