"""What every runner shares: its interface, its outputs, the seeds' keys, and the loop over
evaluation periods.

A runner (`npvdqn.runners.make_runner`) is chosen once per config: `CompiledRunner` for JAX
environments (the whole run one compiled program per period), `HostRunner` for `gymnasium:`
ones (the environment steps in Python, the agent is compiled). Both run the same training step
(`npvdqn.runners.step`) and the same greedy-episode draws (`npvdqn.runners.greedy`) and return
the same `TrainOutput`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from npvdqn.config import Config
from npvdqn.core.agent import UpdateMetrics
from npvdqn.runners.greedy import GreedyCarry
from npvdqn.runners.step import StepRecord


class TrainOutput(NamedTuple):
    """What `train` returns; every leaf has a leading seed axis."""

    steps: StepRecord  # [S, T]
    metrics: UpdateMetrics  # [S, T, ...]
    eval_returns: jax.Array  # [S, num_evals, eval_episodes]
    eval_lengths: jax.Array  # [S, num_evals, eval_episodes]
    final: Any  # the runner's state after the last step, [S, ...]


class PeriodOutput(NamedTuple):
    """What one evaluation period returns; every leaf has a leading seed axis."""

    steps: StepRecord  # [S, eval_every]
    metrics: UpdateMetrics  # [S, eval_every, ...]
    eval_returns: jax.Array  # [S, eval_episodes]
    eval_lengths: jax.Array  # [S, eval_episodes]


class Trainer(NamedTuple):
    """A run as two pure functions: `init(keys[S])` and `period(runners, keys, p)`.

    `period` advances every seed by `eval_every` environment steps, then evaluates; a whole run
    is `init` followed by `period` for p = 0 … num_evals − 1. The CLI calls the compiled
    `period` from Python once per period (progress bar, checkpoints); `make_train` scans it.
    """

    init: Callable[[jax.Array], Any]
    period: Callable[[Any, jax.Array, jax.Array], tuple[Any, PeriodOutput]]


class PeriodObserver(Protocol):
    """Called on the host after each evaluation period (progress, logging, checkpoints).

    `periods_done` counts the finished periods (1-based); `output` is that period's numpy
    output; `runners` is the runner's batched state after it (do not modify it).
    """

    def __call__(self, periods_done: int, output: PeriodOutput, runners: Any) -> None: ...


class Spaces(NamedTuple):
    """What the agent needs to know of an environment's spaces."""

    num_actions: int
    obs_shape: tuple[int, ...]  # flat, what the network sees: (D,)
    action_start: int  # the env's actions are action_start … action_start + n − 1
    env_obs_shape: tuple[int, ...]  # the env's own (1-D or 2-D)


class Runner(Protocol):
    """What every runner does: train a config's run period by period, save and check its
    state, and play greedy episodes of its agents; see `npvdqn.runners.make_runner`.

    Built once per run (a `gymnasium:` runner makes its environment to read the spaces) and
    handed to whatever else the run needs: the checkpointer, a resumed run, a saved agent.
    """

    config: Config
    spaces: Spaces

    def run(self, *, observers: Sequence[PeriodObserver] = (),
            start_from: Any = None) -> tuple[TrainOutput, dict]:
        """Train every seed, one evaluation period at a time, each period's output handed to
        `observers`; `start_from` (a checkpoint) continues a stopped run so that the joined
        run is the uninterrupted one. Returns the output and its timings."""

    def templates(self) -> tuple[Any, PeriodOutput]:
        """Shapes and dtypes (`jax.eval_shape`) of the runner's state and of one period's output,
        to check a checkpoint against."""

    def saved_state(self, runners: Any) -> tuple[Any, bytes | None]:
        """What a checkpoint stores of `runners`: the array state, and any other bytes it
        needs to resume (None: it cannot be saved whole, so the run cannot resume)."""

    def greedy_episodes(self, params: Any, *, episodes: int, seed: int
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Returns and lengths of `episodes` greedy episodes of one seed's `params`."""

    def greedy_rollout(self, params: Any, *, seed: int) -> GreedyCarry:
        """One recorded greedy episode of one seed's `params` (for render), its keys drawn
        from `seed`; ConfigError where the runner's environments cannot record their states."""


def eval_period_keys(keys: jax.Array, period) -> jax.Array:
    """The greedy episodes' keys of evaluation `period`, [S, E] from the seed keys [S]: a
    stream of its own, so the evaluation settings never change training."""
    return jax.vmap(lambda k: jax.random.fold_in(jax.random.fold_in(k, 1 << 30), period))(keys)


def evaluate_greedy(config: Config, play: Callable, params: Any, keys: jax.Array, period
                    ) -> tuple[jax.Array, jax.Array]:
    """Evaluation `period`'s greedy episodes of every seed: returns and lengths [S, E], each
    episode `play(params, key)` (`greedy.play_greedy`) with its keys of `eval_period_keys`."""
    episode_keys = jax.vmap(partial(jax.random.split, num=config.eval_episodes))(
        eval_period_keys(keys, period))

    def per_seed(params_of_seed, keys_of_seed):
        ends = jax.vmap(play, in_axes=(None, 0))(params_of_seed, keys_of_seed)
        return ends.episode_return, ends.length

    return jax.vmap(per_seed)(params, episode_keys)


def join_periods(outputs: PeriodOutput, final: Any) -> TrainOutput:
    """Join per-period outputs stacked on a leading period axis ([P, S, …]) into one run.

    Works on jax and numpy arrays alike (the runners join numpy copies of each period).
    """
    def steps_major(x):  # [P, S, E, ...] -> [S, P*E, ...]
        x = x.swapaxes(0, 1)
        return x.reshape(x.shape[0], -1, *x.shape[3:])

    return TrainOutput(
        steps=jax.tree.map(steps_major, outputs.steps),
        metrics=jax.tree.map(steps_major, outputs.metrics),
        eval_returns=outputs.eval_returns.swapaxes(0, 1),  # [P, S, E] -> [S, P, E]
        eval_lengths=outputs.eval_lengths.swapaxes(0, 1),
        final=final,
    )


def seed_keys(config: Config) -> jax.Array:
    """One key per seed, from the seed number alone (seed i is the same run in any batch).

    Built in one vectorised call, the same keys as `jnp.stack([jax.random.key(s) ...])`
    (whose cost grew with the square of the seeds: 30 s for 4,000); config.validate keeps the
    last seed within int32, where the two agree bit for bit."""
    return jax.vmap(jax.random.key)(jnp.asarray(config.seed_list, dtype=jnp.int32))


def loop_periods(period: Callable, runners: Any, keys: jax.Array, *, first: int, last: int,
                 on_period: Callable[[int, PeriodOutput, Any], None]) -> Any:
    """Call the compiled `period(runners, keys, p)` for p = first … last − 1, each period's
    output fetched to numpy and handed to `on_period(p + 1, output, runners)`."""
    for index in range(first, last):
        runners, output = period(runners, keys, jnp.int32(index))
        on_period(index + 1, jax.device_get(output), runners)
    return runners


def stack_periods(outputs: Sequence[PeriodOutput], final: Any) -> TrainOutput:
    """The run from its periods' numpy outputs, in order."""
    return join_periods(jax.tree.map(lambda *xs: np.stack(xs), *outputs), final)
