"""npvdqn: NPV-DQN and DQN in JAX, the paper's two test beds, and tools to test its claims.

Importing the package registers the patrol gridworld with Gymnasium as `npvdqn/PatrolGrid-v0`.
"""

from npvdqn import envs  # noqa: F401  (registers npvdqn/PatrolGrid-v0)
from npvdqn.api import resume, train
from npvdqn.config import Config
from npvdqn.errors import CheckpointError, ConfigError
from npvdqn.policy import load_agent
from npvdqn.results import RunResult, read_run, write_run
from npvdqn.runners import make_train

__all__ = ["CheckpointError", "Config", "ConfigError", "RunResult", "load_agent", "make_train",
           "read_run", "resume", "train", "write_run"]
__version__ = "0.1.0"
