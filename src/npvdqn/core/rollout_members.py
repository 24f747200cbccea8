"""Which learner of the rollout runner a config names: PPO's (`actor_critic`) or PQN's
(`pqn_member`), each a `RolloutMember`."""

from __future__ import annotations

from npvdqn.config import Config
from npvdqn.core.actor_critic import RolloutMember, make_rollout_member
from npvdqn.core.pqn_member import make_pqn_member


def rollout_member(config: Config, num_actions: int) -> RolloutMember:
    """The config's rollout learner (`config.on_rollouts`): PQN for `pqn`/`npv-pqn`, else
    PPO."""
    if config.is_pqn:
        return make_pqn_member(config, num_actions)
    return make_rollout_member(config, num_actions)
