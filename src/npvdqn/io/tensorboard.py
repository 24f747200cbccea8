"""Optional TensorBoard logging of a training run, written as it runs, one period at a time.

    npvdqn train --env gridworld --seeds 3 --tensorboard runs/tb
    tensorboard --logdir runs/tb        # TensorBoard itself is not a dependency

    from npvdqn.io.tensorboard import TensorBoardLogger
    npvdqn.train(config, observers=[TensorBoardLogger("runs/tb", config)])

A PeriodObserver (see npvdqn.api): after each evaluation period it writes, for every seed in
its own run `DIR/seed_<seed>/` (so TensorBoard overlays the seeds), against the global step:

- `episode/COLUMN` for each column of episodes.csv (`return`, `length`, `terminated`,
  `short_frac`: the share of the episode's steps that took Q''s action, `differ_frac`) at the
  step each training episode ended;
- `eval/return` and `eval/length`, the means over the greedy evaluation episodes;
- per bin of `log_every` steps (bins split at evaluation boundaries): each metric of
  train_log.csv averaged over the bin's gradient steps, tagged `FIELD/HEAD` (`loss/long`,
  `target_var/short`, `q_mean/…`) or `FIELD` (`target_var_short_sameq`), and
  `policy/short_rate` (Q' selection rate: the share of the bin's steps that took Q''s action),
  `policy/short_differ_rate` (… where it differed from argmax Q) and `policy/epsilon`.

The writer is tensorboardX (the `tensorboard` extra), not TensorFlow or PyTorch. Nothing is
written before the first period ends, so a run refused at the start leaves no folder behind.
Logging only reads the period's outputs; it never changes a result.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from npvdqn.config import Config, ConfigError
from npvdqn.io.tables import EPISODE_FIELDS, EVAL_FIELDS, epsilon_column, metric_columns
from npvdqn.runners import PeriodOutput


class TensorBoardLogger:
    """Write a run's returns, losses, Q' selection rate and ε to TensorBoard, seed by seed."""

    def __init__(self, logdir: str | Path, config: Config):
        try:
            import tensorboardX  # noqa: F401
        except ImportError:
            raise ConfigError("tensorboard", str(logdir), "needs tensorboardX: "
                              "pip install 'npvdqn[tensorboard]'") from None
        self.logdir = Path(logdir)
        self.config = config
        self.writers = None

    def _open(self) -> list:
        from tensorboardX import SummaryWriter

        writers = [SummaryWriter(str(self.logdir / f"seed_{seed}"))
                   for seed in self.config.seed_list]
        for writer in writers:
            writer.add_text("config", f"```\n{self.config.to_json()}\n```", 0)
        return writers

    def __call__(self, periods_done: int, output: PeriodOutput, runners: Any) -> None:
        if self.writers is None:
            self.writers = self._open()
        start = (periods_done - 1) * self.config.eval_every  # steps before this period
        for s, writer in enumerate(self.writers):
            self._episodes(writer, output, s, start)
            self._bins(writer, output, s, start)
            end = start + self.config.eval_every
            for column, name in EVAL_FIELDS.items():
                writer.add_scalar(f"eval/{column}", float(np.mean(getattr(output, name)[s])), end)
            writer.flush()  # visible in TensorBoard now, not at the end of the run
        if periods_done == self.config.num_evals:
            self.close()

    def _episodes(self, writer, output: PeriodOutput, s: int, start: int) -> None:
        steps = output.steps
        for t in np.flatnonzero(steps.done[s]):
            step = start + int(t) + 1
            for column, name in EPISODE_FIELDS.items():
                writer.add_scalar(f"episode/{column}", float(getattr(steps, name)[s, t]), step)

    def _bins(self, writer, output: PeriodOutput, s: int, start: int) -> None:
        m, steps = output.metrics, output.steps
        period = self.config.eval_every
        for low in range(0, period, self.config.log_every):
            high = min(low + self.config.log_every, period)
            step = start + high
            updated = np.asarray(m.updated[s, low:high], dtype=bool)  # [B]
            if updated.any():
                for column in metric_columns(self.config):
                    values = column.values(m)[s, low:high]
                    writer.add_scalar(column.tag, float(values[updated].mean()), step)
            writer.add_scalar("policy/short_rate", float(steps.took_short[s, low:high].mean()),
                              step)
            writer.add_scalar("policy/short_differ_rate",
                              float(steps.differed[s, low:high].mean()), step)
            if not self.config.is_ppo:  # PPO samples its policy: no ε
                writer.add_scalar("policy/epsilon",
                                  float(epsilon_column(self.config, np.array([step]))[0]), step)

    def close(self) -> None:
        """Flush and close every seed's event file (also done after the run's last period)."""
        for writer in self.writers or ():
            writer.close()
        self.writers = None

    def __enter__(self) -> TensorBoardLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
