"""Training on any Gymnasium environment: the environment steps on the host, the agent is compiled.

`--env gymnasium:ID` runs `gymnasium.make(ID)` (Discrete actions, Box observations) in a
`gymnasium.vector.SyncVectorEnv` with one environment per seed, seeded with the seed numbers, so
all seeds step together. Per environment step the Python loop makes two compiled calls, both
batched over seeds: `act` (the NPV selector, or ε-greedy DQN) and `learn` (store the transition,
maybe one gradient step, maybe copy the targets), the same learner functions
(`npvdqn.agent.make_agent`) and replay (`npvdqn.replay`) as the compiled trainer, in the same
order. Termination and truncation are stored exactly as Gymnasium reports them, and the stored
next observation of an episode's last step is its true final observation (the vector env runs
in SAME_STEP autoreset mode and reports it in `info["final_obs"]`); only termination cuts the
bootstrap.

Greedy evaluation (ε = 0, NPV keeps its selector) runs every `eval_every` steps on separate
vector envs, `eval_episodes` per seed, seeded from (seed, evaluation index); an evaluation
episode is cut after the env's `max_episode_steps` (10,000 if it has none). The output has the
compiled trainer's structure (`TrainOutput`), so `results.from_output` writes the same folder.
A run is deterministic given its seeds (JAX keys from the seed numbers, envs seeded likewise).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import flax.struct
import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

from npvdqn import replay
from npvdqn.agent import AgentState, UpdateMetrics, make_agent
from npvdqn.config import Config, ConfigError
from npvdqn.trainer import (
    PeriodOutput,
    StepRecord,
    TrainOutput,
    copies_targets_at,
    epsilon_at,
    join_periods,
    learns_at,
)

GYMNASIUM_PREFIX = "gymnasium:"
SUPPORTED = "supported: Discrete actions and Box observations (vectors, or 2-D arrays, flattened)"
EVAL_STEP_CAP = 10_000
# Fields the compiled functions do not depend on (the host loop reads them).
HOST_ONLY_FIELDS = ("env", "seeds", "seed", "steps", "eps_start", "eps_end",
                    "exploration_fraction", "eval_every", "eval_episodes", "log_every",
                    "checkpoint_every", "grid_half_width", "grid_goals", "grid_max_steps")


@flax.struct.dataclass
class HostState:
    """The compiled side of a host run; every leaf has a leading seed axis."""

    agent: AgentState
    buffer: replay.ReplayBuffer
    key: jax.Array


def env_id(config: Config) -> str:
    return config.env.removeprefix(GYMNASIUM_PREFIX)


def inspect_env(config: Config) -> tuple[int, tuple[int, ...]]:
    """(num_actions, flat observation shape) of the config's Gymnasium env; ConfigError if it
    cannot be made or its spaces are not supported."""
    try:
        env = gymnasium.make(env_id(config))
    except (gymnasium.error.Error, ImportError) as error:
        raise ConfigError("env", config.env, f"Gymnasium cannot make it ({error})") from error
    try:
        action_space, obs_space = env.action_space, env.observation_space
    finally:
        env.close()
    if not isinstance(action_space, gymnasium.spaces.Discrete):
        raise ConfigError("env", config.env,
                          f"its action space is {type(action_space).__name__}; " + SUPPORTED)
    if not isinstance(obs_space, gymnasium.spaces.Box) or len(obs_space.shape) >= 3:
        raise ConfigError("env", config.env, f"its observation space is {obs_space} (images need "
                          "a convolutional network, which npvdqn does not have); " + SUPPORTED)
    return int(action_space.n), (int(np.prod(obs_space.shape)),)


def _vector_env(config: Config, num_envs: int) -> gymnasium.vector.SyncVectorEnv:
    return gymnasium.vector.SyncVectorEnv(
        [lambda: gymnasium.make(env_id(config)) for _ in range(num_envs)],
        autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)


def _flat(obs: np.ndarray, num_envs: int) -> np.ndarray:
    return np.asarray(obs, np.float32).reshape(num_envs, -1)


def _compiled(config: Config, num_actions: int, obs_shape: tuple[int, ...]) -> _Compiled:
    """The run's compiled functions, shared by runs that differ only in HOST_ONLY_FIELDS (so a
    second run of a setting does not compile again)."""
    key = (tuple(sorted((name, value) for name, value in config.to_dict().items()
                        if name not in HOST_ONLY_FIELDS)), num_actions, obs_shape)
    if key not in _COMPILED:
        if len(_COMPILED) >= 8:
            _COMPILED.pop(next(iter(_COMPILED)))
        _COMPILED[key] = _Compiled(config, num_actions, obs_shape)
    return _COMPILED[key]


_COMPILED: dict[tuple, _Compiled] = {}


class _Compiled:
    """The batched compiled functions of a host run (they read no HOST_ONLY_FIELDS)."""

    def __init__(self, config: Config, num_actions: int, obs_shape: tuple[int, ...]):
        agent_fns = make_agent(config, num_actions)
        self.obs_shape = obs_shape

        def init(key) -> HostState:
            net_key, run_key = jax.random.split(key)
            agent = agent_fns.init(net_key, jnp.zeros(obs_shape, jnp.float32))
            return HostState(agent, replay.init_buffer(config.buffer_size, obs_shape), run_key)

        def act(keys, params, obs, epsilon):
            """Act for every seed: (keys, action, took_short, differed), each [S]."""
            keys, act_keys = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
            action, took_short, differed = jax.vmap(agent_fns.act, in_axes=(0, 0, 0, None))(
                act_keys, params, obs, epsilon)
            return keys, action, took_short, differed

        def learn_one(agent, buffer, key):
            key, sample_key = jax.random.split(key)
            return (*agent_fns.learn(agent, replay.sample(buffer, sample_key,
                                                          config.batch_size)), key)

        def skip_one(agent, buffer, key):
            return (*agent_fns.skip_learn(agent), key)

        def learn(state: HostState, transition: replay.Transition, step
                  ) -> tuple[HostState, UpdateMetrics]:
            """Store every seed's transition, then learn and copy targets as the trainer does."""
            buffer = jax.vmap(replay.add)(state.buffer, transition)
            agent, metrics, keys = jax.lax.cond(learns_at(config, step), jax.vmap(learn_one),
                                                jax.vmap(skip_one), state.agent, buffer,
                                                state.key)
            agent = jax.lax.cond(copies_targets_at(config, step),
                                 jax.vmap(agent_fns.copy_targets), lambda a: a, agent)
            return HostState(agent, buffer, keys), _pack(metrics)

        def greedy(params, obs, eval_keys, t):
            """Greedy actions [S, E] for evaluation observations [S, E, D] at eval step t."""
            def per_seed(p, o, k):
                keys = jax.random.split(jax.random.fold_in(k, t), o.shape[0])
                return jax.vmap(agent_fns.act, in_axes=(0, None, 0, None))(keys, p, o, 0.0)[0]
            return jax.vmap(per_seed)(params, obs, eval_keys)

        self.init = jax.jit(jax.vmap(init))
        self.act = jax.jit(act)
        self.learn = jax.jit(learn, donate_argnums=0)
        self.greedy = jax.jit(greedy)


def _pack(metrics: UpdateMetrics) -> jax.Array:
    """One float32 array [S, 3H + 2] per step, so the host fetches one array, not five."""
    return jnp.concatenate([jnp.reshape(x, (x.shape[0], -1)).astype(jnp.float32)
                            for x in metrics], axis=1)


def _unpack(packed: np.ndarray, num_horizons: int) -> UpdateMetrics:
    """`_pack` undone for a period's stack [S, T, 3H + 2]."""
    h = num_horizons
    cuts = np.cumsum([1, h, h, 1])
    updated, loss, target_var, sameq, q_mean = np.split(packed, cuts, axis=-1)
    return UpdateMetrics(updated[..., 0].astype(bool), loss, target_var, sameq[..., 0], q_mean)


def _evaluate(compiled: _Compiled, envs, params, eval_keys, config: Config, period: int,
              action_start: int, step_cap: int) -> tuple[np.ndarray, np.ndarray]:
    """`eval_episodes` greedy episodes per seed, all at once: returns and lengths [S, E]."""
    num_seeds, num_episodes = config.seeds, config.eval_episodes
    seeds = [int(x) for s in config.seed_list
             for x in np.random.SeedSequence((s, period)).generate_state(num_episodes)]
    obs, _ = envs.reset(seed=seeds)
    returns = np.zeros(num_seeds * num_episodes, np.float32)
    lengths = np.zeros(num_seeds * num_episodes, np.int32)
    running = np.ones(num_seeds * num_episodes, bool)
    keys = jax.vmap(lambda k: jax.random.fold_in(k, period))(eval_keys)
    for t in range(step_cap):
        batch = _flat(obs, len(seeds)).reshape(num_seeds, num_episodes, -1)
        action = np.asarray(compiled.greedy(params, batch, keys, t)).reshape(-1)
        obs, reward, terminated, truncated, _ = envs.step(action + action_start)
        returns += np.where(running, reward, 0).astype(np.float32)
        lengths += running
        running &= ~(terminated | truncated)
        if not running.any():
            break
    shape = (num_seeds, num_episodes)
    return returns.reshape(shape), lengths.reshape(shape)


def _warm_up(compiled: _Compiled, state: HostState, eval_keys, config: Config) -> None:
    """Compile the step functions before the clock of the run starts; changes no state."""
    num_seeds, size = config.seeds, compiled.obs_shape[0]
    obs = np.zeros((num_seeds, size), np.float32)
    _, action, _, _ = compiled.act(state.key, state.agent.params, obs, np.float32(1.0))
    transition = replay.Transition(obs, action, np.zeros(num_seeds, np.float32), obs,
                                   np.zeros(num_seeds, bool))
    copy = jax.tree.map(jnp.copy, state)  # learn donates its state
    jax.block_until_ready(compiled.learn(copy, transition, np.int32(config.learning_starts)))
    eval_obs = np.zeros((num_seeds, config.eval_episodes, size), np.float32)
    jax.block_until_ready(compiled.greedy(state.agent.params, eval_obs, eval_keys, 0))


class _Episodes(NamedTuple):
    """Running totals of every seed's episode in progress (numpy, [S])."""

    ret: np.ndarray  # float32
    length: np.ndarray  # int32
    short_steps: np.ndarray  # int32
    differ_steps: np.ndarray  # int32


def _true_next_obs(next_obs: np.ndarray, info: dict) -> np.ndarray:
    """The next observations with each finished episode's final one in place of its reset one."""
    true_next = next_obs.copy()
    for i in np.flatnonzero(info.get("_final_obs", ())):
        true_next[i] = np.asarray(info["final_obs"][i], np.float32).reshape(-1)
    return true_next


def _train_period(compiled: _Compiled, envs, state: HostState, obs: np.ndarray,
                  episodes: _Episodes, config: Config, period: int, action_start: int):
    """`eval_every` environment steps of every seed: (state, obs, episodes, steps, metrics)."""
    records, metrics = [], []
    for t in range(period * config.eval_every, (period + 1) * config.eval_every):
        keys, action, took_short, differed = compiled.act(
            state.key, state.agent.params, obs, np.float32(epsilon_at(config, t)))
        action, took_short, differed = jax.device_get((action, took_short, differed))
        next_obs, reward, terminated, truncated, info = envs.step(action + action_start)
        next_obs, reward = _flat(next_obs, len(obs)), np.asarray(reward, np.float32)
        transition = replay.Transition(obs, action, reward, _true_next_obs(next_obs, info),
                                       terminated)
        state, step_metrics = compiled.learn(state.replace(key=keys), transition, np.int32(t))
        metrics.append(step_metrics)
        ep = _Episodes(episodes.ret + reward, episodes.length + 1,
                       episodes.short_steps + took_short, episodes.differ_steps + differed)
        done = terminated | truncated
        records.append(StepRecord(done, terminated, ep.ret, ep.length,
                                  (ep.short_steps / ep.length).astype(np.float32),
                                  (ep.differ_steps / ep.length).astype(np.float32),
                                  took_short, differed))
        episodes = _Episodes(*(np.where(done, 0, x).astype(x.dtype) for x in ep))
        obs = next_obs
    steps = StepRecord(*(np.stack(column, axis=1) for column in zip(*records, strict=True)))
    packed = np.stack(jax.device_get(metrics), axis=1)  # [S, eval_every, 3H + 2]
    return state, obs, episodes, steps, _unpack(packed, config.num_horizons)


def run_host(config: Config, *, observers: Sequence[Any] = ()) -> tuple[TrainOutput, dict]:
    """Train every seed of a `gymnasium:` config; the same output and timings as run_periods.

    `observers` are called after each evaluation period as `observe(periods_done, output,
    state)` with the period's numpy `PeriodOutput` and the `HostState` (see api.PeriodObserver).
    """
    num_actions, obs_shape = inspect_env(config)
    num_seeds = config.seeds
    envs = _vector_env(config, num_seeds)
    eval_envs = _vector_env(config, num_seeds * config.eval_episodes)
    action_start = int(envs.single_action_space.start)
    spec = envs.envs[0].spec
    step_cap = spec.max_episode_steps if spec and spec.max_episode_steps else EVAL_STEP_CAP
    compiled = _compiled(config, num_actions, obs_shape)

    start = time.perf_counter()
    seed_keys = jnp.stack([jax.random.key(s) for s in config.seed_list])
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1 << 30))(seed_keys)
    state = compiled.init(seed_keys)
    _warm_up(compiled, state, eval_keys, config)
    compile_seconds = time.perf_counter() - start

    start = time.perf_counter()
    try:
        obs, _ = envs.reset(seed=config.seed_list)
        obs = _flat(obs, num_seeds)
        episodes = _Episodes(np.zeros(num_seeds, np.float32),
                             *(np.zeros(num_seeds, np.int32) for _ in range(3)))
        outputs = []
        for period in range(config.num_evals):
            state, obs, episodes, steps, metrics = _train_period(
                compiled, envs, state, obs, episodes, config, period, action_start)
            returns, lengths = _evaluate(compiled, eval_envs, state.agent.params, eval_keys,
                                         config, period, action_start, step_cap)
            outputs.append(PeriodOutput(steps, metrics, returns, lengths))
            for observe in observers:
                observe(period + 1, outputs[-1], state)
    finally:
        envs.close()
        eval_envs.close()
    state = jax.block_until_ready(state)
    run_seconds = time.perf_counter() - start
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *outputs)
    return join_periods(stacked, state), {"compile_seconds": compile_seconds,
                                          "run_seconds": run_seconds}
