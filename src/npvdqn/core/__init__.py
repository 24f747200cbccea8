"""The pure maths of NPV-DQN, unbatched and free of any loop or environment.

Losses and TD targets, the action selector, the Q-networks, the replay memory, the schedules
(ε, when to learn, when to copy the targets) and the agent that combines them
(`make_agent`). The runners (`npvdqn.runners`) batch and loop these functions; nothing here
imports a runner, a results file or the analysis.
"""
