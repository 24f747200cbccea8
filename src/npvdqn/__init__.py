"""npvdqn: NPV-DQN and DQN in JAX, the paper's two test beds, and tools to test its claims.

    import npvdqn
    result = npvdqn.train(npvdqn.Config(env="gridworld", seeds=2, steps=10_000),
                          out="runs/grid", checkpoints=True)   # checkpoints: a saved agent
    policy = npvdqn.load_agent("runs/grid")                    # seed 0's greedy policy
    returns, lengths = npvdqn.greedy_episodes(policy, episodes=5)
    npvdqn.render_gif(policy.config, npvdqn.greedy_rollout(policy), "grid.gif")

Importing the package registers the patrol gridworld with Gymnasium as `npvdqn/PatrolGrid-v0`
and, before JAX's backend starts, turns off an XLA CPU scheduler that can hang a run
(`npvdqn.runners.threads.no_scheduler_hang`; the flag goes into XLA_FLAGS; where the backend
has started already, a warning says so).
"""

from npvdqn.runners.threads import no_scheduler_hang

no_scheduler_hang()  # before any import below could start JAX's backend

from npvdqn import envs  # noqa: F401  (registers npvdqn/PatrolGrid-v0)
from npvdqn.api import resume, train
from npvdqn.config import Config
from npvdqn.errors import CheckpointError, ConfigError
from npvdqn.io.folders import read_run, write_run
from npvdqn.io.render import render_gif
from npvdqn.io.tables import RunResult
from npvdqn.policy import Policy, greedy_episodes, greedy_rollout, load_agent
from npvdqn.runners import make_train

__all__ = ["CheckpointError", "Config", "ConfigError", "Policy", "RunResult", "greedy_episodes",
           "greedy_rollout", "load_agent", "make_train", "read_run", "render_gif", "resume",
           "train", "write_run"]
__version__ = "0.1.0"
