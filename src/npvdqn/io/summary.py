"""A finished run's summary.json (final returns, acting shares, divergence, timings) and its
`RunResult`, from the trainer's arrays."""

from __future__ import annotations

import numpy as np
import pandas as pd

from npvdqn.config import Config
from npvdqn.io.divergence import LARGE_LIMITS, first_bad_value
from npvdqn.io.provenance import provenance
from npvdqn.io.tables import RunResult, episodes_table, evals_table, train_log_table


def summarize(config: Config, episodes: pd.DataFrame, evals: pd.DataFrame,
              steps, metrics, timings: dict) -> dict:
    final_step = evals["step"].max()
    final_eval = evals[evals["step"] == final_step].groupby("seed")["return"].mean()
    last_episodes = episodes.groupby("seed").tail(10).groupby("seed")["return"].mean()
    took_short = np.asarray(steps.took_short)
    differed = np.asarray(steps.differed)
    acting_head = np.asarray(steps.acting_head)
    total_steps = config.steps * config.seeds
    return {
        "env": config.env,
        "algo": config.algo,
        "seeds": config.seed_list,
        "steps": config.steps,
        "final_eval_return_mean": float(final_eval.mean()),
        "final_eval_return_per_seed": [float(x) for x in final_eval.to_numpy()],
        "last10_train_return_mean": float(last_episodes.mean()),
        "episodes_per_seed": [int(x) for x in episodes.groupby("seed").size().to_numpy()],
        "acting": config.acting,
        "short_frac": float(took_short.mean()),
        "short_differ_frac": float(differed.mean()),
        # The share of steps each short head acted on (gamma_short's order).
        "short_frac_per_head": [float((acting_head == h).mean())
                                for h in range(1, config.num_horizons)],
        # The first non-finite loss, Q or TD-target variance (a run kept going with
        # on_divergence="warn"), and the first finite one beyond LARGE_Q or LARGE_LOSS.
        "divergence": first_bad_value(config, metrics),
        "large_values": first_bad_value(config, metrics, large=True),
        "large_value_limits": dict(LARGE_LIMITS),
        "compile_seconds": timings.get("compile_seconds"),
        "run_seconds": timings.get("run_seconds"),
        "steps_per_second": (total_steps / timings["run_seconds"]
                             if timings.get("run_seconds") else None),
    }


def from_output(config: Config, output, timings: dict | None = None,
                made_by: dict | None = None) -> RunResult:
    """Turn the arrays that `train` returns into the run's tables and summary; `made_by`: the
    provenance taken when the training started (the checkout may change during a long run),
    else now."""
    timings = timings or {}
    episodes = episodes_table(config, output.steps)
    evals = evals_table(config, output)
    train_log = train_log_table(config, output)
    summary = summarize(config, episodes, evals, output.steps, output.metrics, timings)
    return RunResult(config, episodes, evals, train_log, summary, made_by or provenance())
