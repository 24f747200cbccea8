"""One training step, two runners: the patrol gridworld run compiled (`--env gridworld`) and on
the host through Gymnasium (`--env gymnasium:npvdqn/PatrolGrid-v0`) is the same run.

The gridworld is deterministic, so only the agent's keys could make the two differ; the host
runner draws them as the compiled one does (npvdqn.runners.step, npvdqn.runners.greedy).
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from npvdqn.config import Config
from npvdqn.core.agent import make_agent
from npvdqn.envs import PatrolGridParams
from npvdqn.runners import CompiledRunner, HostRunner, env_for, make_runner
from npvdqn.runners.greedy import play_greedy

SHORT = dict(seeds=2, steps=4000, eval_every=2000, learning_starts=500, eval_episodes=2)


@pytest.fixture(scope="module", params=["npv", "dqn"])
def both(request):
    compiled = make_runner(Config(env="gridworld", algo=request.param, **SHORT))
    host = make_runner(Config(env="gymnasium:npvdqn/PatrolGrid-v0", algo=request.param,
                              **SHORT))
    assert isinstance(compiled, CompiledRunner) and isinstance(host, HostRunner)
    return request.param, compiled.run()[0], host.run()[0]


def test_the_same_episodes_in_both_runners(both):
    algo, compiled, host = both
    for name in ("done", "terminated", "episode_length", "episode_short_frac",
                 "episode_differ_frac", "took_short", "differed"):
        np.testing.assert_array_equal(getattr(host.steps, name), getattr(compiled.steps, name),
                                      err_msg=name)
    np.testing.assert_allclose(host.steps.episode_return, compiled.steps.episode_return,
                               rtol=1e-6)
    assert compiled.steps.done.sum() == 2 * 4000 // 1000  # 1,000-step episodes, 2 seeds
    if algo == "npv":  # the selector acted, so its draws were compared too
        assert compiled.steps.took_short.any()


def test_the_same_learning_and_evaluations_in_both_runners(both):
    _, compiled, host = both
    for name, value in compiled.metrics._asdict().items():
        np.testing.assert_allclose(getattr(host.metrics, name), value, rtol=1e-6, err_msg=name)
    np.testing.assert_allclose(host.eval_returns, compiled.eval_returns, rtol=1e-6)
    np.testing.assert_array_equal(host.eval_lengths, compiled.eval_lengths)


def test_a_recorded_greedy_episode_is_the_unrecorded_one():
    config = Config(env="gridworld", algo="npv", grid_max_steps=30)
    env, params = env_for(config)
    agent = make_agent(config, env.num_actions(params))
    net = agent.init(jax.random.key(0), np.zeros(4, np.float32)).params
    plain = play_greedy(env, params, agent.act, net, jax.random.key(3))
    recorded = play_greedy(env, params, agent.act, net, jax.random.key(3), record=True)
    assert (int(plain.length), float(plain.episode_return)) == (30, float(recorded.episode_return))
    assert int(recorded.length) == 30 and plain.trace is None
    np.testing.assert_allclose(recorded.trace.rewards.sum(), plain.episode_return, rtol=1e-6)
    # The last recorded state is where the episode ended.
    np.testing.assert_array_equal(recorded.trace.env_states.position[30],
                                  recorded.env_state.position)


def test_the_gridworld_env_takes_the_configs_grid_fields():
    config = Config(env="gridworld", grid_half_width=2, grid_goals=3, grid_max_steps=50)
    _, params = env_for(config)
    assert params == config.grid_params == PatrolGridParams(half_width=2, num_goals=3,
                                                            max_steps=50)
