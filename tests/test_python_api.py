"""From Python alone: train into a folder, open the saved agent, play it, render it, with the
functions `import npvdqn` exports."""

from __future__ import annotations

import numpy as np
import pytest

import npvdqn

GRID = npvdqn.Config(env="gridworld", seeds=2, steps=1200, eval_every=600, learning_starts=600,
                     eval_episodes=1, grid_max_steps=50)


def test_a_run_trained_without_checkpoints_says_how_to_save_the_agent(tmp_path):
    npvdqn.train(GRID, out=tmp_path / "run")
    with pytest.raises(npvdqn.CheckpointError, match=r"checkpoints=True"):
        npvdqn.load_agent(tmp_path / "run")


def test_a_run_trained_with_checkpoints_is_an_agent_to_play_and_render(tmp_path):
    npvdqn.train(GRID, out=tmp_path / "run", checkpoints=True)
    policy = npvdqn.load_agent(tmp_path / "run", seed_index=1)
    assert isinstance(policy, npvdqn.Policy) and policy.seed == 1
    returns, lengths = npvdqn.greedy_episodes(policy, episodes=3)
    assert returns.shape == lengths.shape == (3,) and np.all((lengths >= 1) & (lengths <= 50))
    rollout = npvdqn.greedy_rollout(policy)
    assert 1 <= int(rollout.length) <= 50
    frames = npvdqn.render_gif(policy.config, rollout, tmp_path / "grid.gif")
    assert frames == int(rollout.length) + 1
    assert (tmp_path / "grid.gif").read_bytes()[:6] == b"GIF89a"
