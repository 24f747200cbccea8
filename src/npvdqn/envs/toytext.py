"""Gymnasium's toy-text environments (CliffWalking, Taxi, FrozenLake, …) as compiled JAX programs.

    npvdqn train --env toytext:Taxi-v4
    npvdqn train --env toytext:CliffWalking-v1

Each of these is a finite MDP whose full transition table Gymnasium exposes
(`env.unwrapped.P[s][a]` = [(probability, next state, reward, terminated), …], and the start
distribution `initial_state_distrib`). `TabularEnv` is built from that table, so it is the same
MDP by construction: `reset` draws the start state from the start distribution, `step` draws
the next state, reward and termination from the row `P[s][a]`. The observation is the state
one-hot (float32, one entry per state), as an MLP needs. The time limit is Gymnasium's
registered `max_episode_steps`, or `DEFAULT_MAX_STEPS` where it registers none (CliffWalking);
it is a truncation. Options of the environment (`toytext:FrozenLake-v1(is_slippery=false)`)
are passed to `gymnasium.make` as for `gymnax:`.

`optimal_return` is the largest expected undiscounted return within the time limit from the
start distribution (backward induction over the table): the "best" a study normalises to.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from npvdqn.envs.gymnasium_wrapper import make_quietly
from npvdqn.envs.gymnax_adapter import parse_gymnax_id
from npvdqn.errors import ConfigError

TOYTEXT_PREFIX = "toytext:"
DEFAULT_MAX_STEPS = 200


@struct.dataclass
class TabularParams:
    """The table: `next_state`, `reward`, `terminated` and `probability`, each [S, A, K] (K the
    most outcomes of any (s, a); unused outcomes have probability 0), and the start
    distribution [S]."""

    next_state: jax.Array
    reward: jax.Array
    terminated: jax.Array
    probability: jax.Array
    start: jax.Array
    max_steps: int = struct.field(pytree_node=False, default=DEFAULT_MAX_STEPS)


@struct.dataclass
class TabularState:
    state: jax.Array  # int32: the MDP's state index
    time: jax.Array  # int32: steps taken in this episode


def table_of(env) -> dict[str, np.ndarray]:
    """A Gymnasium toy-text env's P and start distribution as padded arrays (numpy)."""
    rows = env.unwrapped.P
    num_states, num_actions = len(rows), len(rows[0])
    width = max(len(rows[s][a]) for s in range(num_states) for a in range(num_actions))
    shape = (num_states, num_actions, width)
    table = {"next_state": np.zeros(shape, np.int32), "reward": np.zeros(shape, np.float32),
             "terminated": np.zeros(shape, bool), "probability": np.zeros(shape, np.float32)}
    for s in range(num_states):
        for a in range(num_actions):
            for k, (p, s2, r, done) in enumerate(rows[s][a]):
                table["next_state"][s, a, k] = s2
                table["reward"][s, a, k] = r
                table["terminated"][s, a, k] = done
                table["probability"][s, a, k] = p
    table["start"] = np.asarray(env.unwrapped.initial_state_distrib, np.float32)
    return table


class TabularEnv:
    """A finite MDP given by its table, with the trainer's environment protocol
    (`npvdqn.envs.gymnax_adapter`): one-hot observations, no auto-reset."""

    def __init__(self, num_states: int, num_actions: int):
        self._num_states = num_states
        self._num_actions = num_actions

    def num_actions(self, params: TabularParams) -> int:
        return self._num_actions

    def observation_shape(self, params: TabularParams) -> tuple[int, ...]:
        return (self._num_states,)

    def _obs(self, state: jax.Array) -> jax.Array:
        return jax.nn.one_hot(state, self._num_states, dtype=jnp.float32)

    def reset(self, key: jax.Array, params: TabularParams):
        state = jax.random.categorical(key, jnp.log(params.start)).astype(jnp.int32)
        return self._obs(state), TabularState(state, jnp.int32(0))

    def step(self, key: jax.Array, state: TabularState, action: jax.Array,
             params: TabularParams):
        p = params.probability[state.state, action]  # [K]
        k = jax.random.categorical(key, jnp.log(p))
        next_state = params.next_state[state.state, action, k]
        time = state.time + 1
        terminated = params.terminated[state.state, action, k]
        truncated = (time >= params.max_steps) & ~terminated
        return (self._obs(next_state), TabularState(next_state, time),
                params.reward[state.state, action, k], terminated, truncated)


def make_gymnasium_table(spec: str):
    """`gymnasium.make` of `ID` or `ID(name=value, ...)`; ConfigError if it is not a toy-text
    env with a transition table."""
    name = TOYTEXT_PREFIX + spec
    env_id, arguments = parse_gymnax_id(spec, prefix=TOYTEXT_PREFIX)
    try:
        env = make_quietly(env_id, **arguments)
    except Exception as error:  # noqa: BLE001 (Gymnasium's errors are of many kinds)
        raise ConfigError("env", name, f"gymnasium.make failed: {error}") from None
    if not hasattr(env.unwrapped, "P") or not hasattr(env.unwrapped, "initial_state_distrib"):
        raise ConfigError("env", name, "not a toy-text env: it has no transition table P "
                                       "(try CliffWalking-v1, Taxi-v4, FrozenLake-v1)")
    return env


def make_toytext_env(spec: str) -> tuple[TabularEnv, TabularParams]:
    """`toytext:ID` -> (env, params) of the compiled MDP."""
    env = make_gymnasium_table(spec)
    table = table_of(env)
    max_steps = env.spec.max_episode_steps or DEFAULT_MAX_STEPS
    num_states, num_actions, _ = table["next_state"].shape
    params = TabularParams(**{k: jnp.asarray(v) for k, v in table.items()},
                           max_steps=int(max_steps))
    return TabularEnv(num_states, num_actions), params


def optimal_return(spec: str) -> float:
    """The largest expected undiscounted return within the time limit, from the start
    distribution: V_T = 0, V_t(s) = max_a Σ_k p_k (r_k + [not terminated_k] V_{t+1}(s'_k)),
    the answer Σ_s start(s) V_0(s)."""
    env = make_gymnasium_table(spec)
    table = {k: v.astype(np.float64) if v.dtype != np.int32 else v
             for k, v in table_of(env).items()}
    horizon = env.spec.max_episode_steps or DEFAULT_MAX_STEPS
    value = np.zeros(table["start"].shape[0])
    continues = 1.0 - table["terminated"]
    for _ in range(horizon):
        q = (table["probability"] * (table["reward"]
                                     + continues * value[table["next_state"]])).sum(axis=-1)
        value = q.max(axis=1)
    return float(table["start"] @ value)
