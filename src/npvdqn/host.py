"""Training on any Gymnasium environment: the environment steps on the host, the agent is compiled.

`--env gymnasium:ID` runs `gymnasium.make(ID)` (Discrete actions, Box observations) in one
`gymnasium.vector.SyncVectorEnv` of `seeds × envs_per_seed` environments, so all seeds step
together. Per vector step the Python loop makes two compiled calls, both batched over seeds and
their environments: `act` (the NPV selector, or ε-greedy DQN) and `learn` (store the N =
envs_per_seed transitions of each seed, then for each of the N environment steps they count for
maybe one gradient step and maybe a target copy), the same learner functions
(`npvdqn.agent.make_agent`) and replay (`npvdqn.replay`) as the compiled trainer, in the same
order. `steps` counts transitions, so N environments per seed give the same number of gradient
steps per transition (replay ratio) as one; ε is that of the vector step's first transition.
Records are kept per transition in the order (vector step, environment), so `episodes.csv`
lists episodes as they end, `step` counting the seed's transitions so far.

Environment j of seed s is seeded with s for j = 0 (so seed s's first environment is the same
for any N) and with a number drawn from `SeedSequence((s, j))` otherwise. Termination and
truncation are stored exactly as Gymnasium reports them, and the stored next observation of an
episode's last step is its true final observation (the vector env runs in SAME_STEP autoreset
mode and reports it in `info["final_obs"]`); only termination cuts the bootstrap.

A host run is checkpointed like a compiled one (`HostRunners`: the compiled state, the current
observations and episode totals; the environments themselves are pickled, random generators
and all, so a resumed run continues exactly when the env pickles faithfully, as Gymnasium's own
environments do). An env that cannot be pickled is reported when the checkpoint is saved.

Greedy evaluation (ε = 0, NPV keeps its selector) runs every `eval_every` steps on separate
vector envs, `eval_episodes` per seed, seeded from (seed, evaluation index); an evaluation
episode is cut after the env's `max_episode_steps` (10,000 if it has none). The output has the
compiled trainer's structure (`TrainOutput`), so `results.from_output` writes the same folder.
A run is deterministic given its seeds (JAX keys from the seed numbers, envs seeded likewise).
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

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
    seed_keys,
)

if TYPE_CHECKING:
    from npvdqn.checkpoint import Checkpoint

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


class _Episodes(NamedTuple):
    """Running totals of every environment's episode in progress (numpy, [S, N])."""

    ret: np.ndarray  # float32
    length: np.ndarray  # int32
    short_steps: np.ndarray  # int32
    differ_steps: np.ndarray  # int32


@flax.struct.dataclass
class HostRunners:
    """A host run between two vector steps: what a checkpoint needs besides the envs' pickle.

    `envs` (not a pytree leaf) are the live Gymnasium environments, seed-major, so that an
    observer (the checkpointer) can pickle them; it is empty in templates and finished runs.
    """

    state: HostState
    obs: np.ndarray  # [S, N, D] float32
    episode: _Episodes  # [S, N]
    envs: tuple = flax.struct.field(pytree_node=False, default=())


def env_id(config: Config) -> str:
    return config.env.removeprefix(GYMNASIUM_PREFIX)


def inspect_env(config: Config) -> tuple[int, tuple[int, ...]]:
    """(num_actions, flat observation shape) of the config's Gymnasium env; ConfigError if it
    cannot be made or its spaces are not supported."""
    found = spaces(config)
    return found.num_actions, found.obs_shape


class Spaces(NamedTuple):
    """What the agent needs to know of a Gymnasium env's spaces."""

    num_actions: int
    obs_shape: tuple[int, ...]  # flat: (D,)
    action_start: int  # Discrete(n, start): the env's actions are start … start + n − 1
    env_obs_shape: tuple[int, ...]  # the env's own (1-D or 2-D)


def spaces(config: Config) -> Spaces:
    """The config's Gymnasium env's spaces; ConfigError if it cannot be made or its spaces are
    not supported."""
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
    return Spaces(int(action_space.n), (int(np.prod(obs_space.shape)),),
                  int(action_space.start), tuple(obs_space.shape))


def _vector_env(config: Config, num_envs: int, envs: Sequence[gymnasium.Env] = ()
                ) -> gymnasium.vector.SyncVectorEnv:
    """`num_envs` new environments in one vector env, or the given (unpickled) ones."""
    fns = ([lambda env=env: env for env in envs] if envs else
           [lambda: gymnasium.make(env_id(config)) for _ in range(num_envs)])
    return gymnasium.vector.SyncVectorEnv(
        fns, autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)


def env_seeds(config: Config) -> list[int]:
    """Reset seeds of the training envs, seed-major: seed s's env j gets s (j = 0) or a number
    drawn from SeedSequence((s, j))."""
    return [s if j == 0 else int(np.random.SeedSequence((s, j)).generate_state(1)[0])
            for s in config.seed_list for j in range(config.envs_per_seed)]


def pickle_envs(runners: HostRunners) -> bytes:
    """The live environments of a host run as bytes; CheckpointError if they do not pickle."""
    from npvdqn.checkpoint import CheckpointError

    try:
        return pickle.dumps(list(runners.envs))
    except Exception as error:  # pickle raises many types (TypeError, PicklingError, ...)
        raise CheckpointError(f"the environments cannot be pickled ({error})") from error


def unpickle_envs(data: bytes, config: Config) -> list[gymnasium.Env]:
    """Environments saved by `pickle_envs`, their number checked against the config (the
    vector env they go into checks that their spaces agree)."""
    from npvdqn.checkpoint import CheckpointError

    try:
        envs = pickle.loads(data)  # noqa: S301 (a checkpoint is trusted input, like torch.load)
    except Exception as error:
        raise CheckpointError(f"the checkpoint's environments cannot be unpickled ({error})"
                              ) from error
    want = config.seeds * config.envs_per_seed
    if not isinstance(envs, list) or len(envs) != want:
        raise CheckpointError(f"the checkpoint holds {len(envs) if isinstance(envs, list) else 0}"
                              f" environments, the config {want} (seeds x envs_per_seed)")
    return envs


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

        num_envs = config.envs_per_seed

        def act_seed(key, params, obs, epsilon):
            """One seed's actions for its N observations [N, D]."""
            if num_envs == 1:
                return jax.tree.map(lambda x: x[None],
                                    agent_fns.act(key, params, obs[0], epsilon))
            return jax.vmap(agent_fns.act, in_axes=(0, None, 0, None))(
                jax.random.split(key, num_envs), params, obs, epsilon)

        def act(keys, params, obs, epsilon):
            """Act for every seed's envs: (keys [S], action, took_short, differed [S, N])."""
            keys, act_keys = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
            action, took_short, differed = jax.vmap(act_seed, in_axes=(0, 0, 0, None))(
                act_keys, params, obs, epsilon)
            return keys, action, took_short, differed

        def learn_one(agent, buffer, key):
            key, sample_key = jax.random.split(key)
            return (*agent_fns.learn(agent, replay.sample(buffer, sample_key,
                                                          config.batch_size)), key)

        def skip_one(agent, buffer, key):
            return (*agent_fns.skip_learn(agent), key)

        def after_step(agent, buffer, keys, step):
            """What follows environment step `step` for every seed: maybe a gradient step,
            maybe a target copy; the metrics packed [S, 3H + 2]."""
            agent, metrics, keys = jax.lax.cond(learns_at(config, step), jax.vmap(learn_one),
                                                jax.vmap(skip_one), agent, buffer, keys)
            agent = jax.lax.cond(copies_targets_at(config, step),
                                 jax.vmap(agent_fns.copy_targets), lambda a: a, agent)
            return agent, keys, _pack(metrics)

        def add_all(buffer, transitions):
            """One seed's N transitions [N, ...] into its buffer, in environment order."""
            if num_envs == 1:
                return replay.add(buffer, jax.tree.map(lambda x: x[0], transitions))
            return jax.lax.scan(lambda b, tr: (replay.add(b, tr), None), buffer,
                                transitions)[0]

        def learn(state: HostState, transition: replay.Transition, step
                  ) -> tuple[HostState, jax.Array]:
            """Store every seed's N transitions [S, N, ...] of environment steps step … step +
            N − 1, then learn and copy targets after each of them as the trainer does;
            the packed metrics [S, N, 3H + 2]."""
            buffer = jax.vmap(add_all)(state.buffer, transition)
            if num_envs == 1:
                agent, keys, packed = after_step(state.agent, buffer, state.key, step)
                return HostState(agent, buffer, keys), packed[:, None]

            def body(carry, i):
                agent, keys = carry
                agent, keys, packed = after_step(agent, buffer, keys, step + i)
                return (agent, keys), packed

            (agent, keys), packed = jax.lax.scan(body, (state.agent, state.key),
                                                 jnp.arange(num_envs, dtype=jnp.int32))
            return HostState(agent, buffer, keys), jnp.moveaxis(packed, 0, 1)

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


def _step_cap(envs: gymnasium.vector.SyncVectorEnv) -> int:
    """The env's `max_episode_steps`, else EVAL_STEP_CAP: where a greedy episode is cut."""
    spec = envs.envs[0].spec
    return spec.max_episode_steps if spec and spec.max_episode_steps else EVAL_STEP_CAP


def _play(envs: gymnasium.vector.SyncVectorEnv, resets: list[int], actions,
          action_start: int) -> tuple[np.ndarray, np.ndarray]:
    """One greedy episode in each of the vector env's envs, all at once, reset with `resets`;
    `actions(flat_obs [E, D], t)` gives the agent's actions. Returns and lengths [E]."""
    num_envs = len(resets)
    obs, _ = envs.reset(seed=resets)
    returns = np.zeros(num_envs, np.float32)
    lengths = np.zeros(num_envs, np.int32)
    running = np.ones(num_envs, bool)
    for t in range(_step_cap(envs)):
        action = np.asarray(actions(_flat(obs, num_envs), t)).reshape(-1)
        obs, reward, terminated, truncated, _ = envs.step(action + action_start)
        returns += np.where(running, reward, 0).astype(np.float32)
        lengths += running
        running &= ~(terminated | truncated)
        if not running.any():
            break
    return returns, lengths


def _evaluate(compiled: _Compiled, envs, params, eval_keys, config: Config, period: int,
              action_start: int) -> tuple[np.ndarray, np.ndarray]:
    """`eval_episodes` greedy episodes per seed, all at once: returns and lengths [S, E]."""
    shape = (config.seeds, config.eval_episodes)
    resets = [int(x) for s in config.seed_list
              for x in np.random.SeedSequence((s, period)).generate_state(shape[1])]
    keys = jax.vmap(lambda k: jax.random.fold_in(k, period))(eval_keys)
    returns, lengths = _play(envs, resets, lambda obs, t: compiled.greedy(
        params, obs.reshape(*shape, -1), keys, t), action_start)
    return returns.reshape(shape), lengths.reshape(shape)


def greedy_episodes(config: Config, act_batch, params, *, episodes: int, seed: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Returns and lengths of `episodes` greedy episodes of one seed's `params` on the host,
    all at once: `act_batch(keys [E], params, obs [E, D])` gives the agent's actions; resets
    are seeded from `seed`, and each episode is cut after the env's step limit."""
    action_start = spaces(config).action_start
    envs = _vector_env(config, episodes)
    resets = [int(x) for x in np.random.SeedSequence(seed).generate_state(episodes)]
    key = jax.random.key(seed)
    try:
        return _play(envs, resets, lambda obs, t: act_batch(
            jax.random.split(jax.random.fold_in(key, t), episodes), params, obs), action_start)
    finally:
        envs.close()


def _warm_up(compiled: _Compiled, state: HostState, eval_keys, config: Config) -> None:
    """Compile the step functions before the clock of the run starts; changes no state."""
    shape = (config.seeds, config.envs_per_seed)
    obs = np.zeros((*shape, compiled.obs_shape[0]), np.float32)
    _, action, _, _ = compiled.act(state.key, state.agent.params, obs, np.float32(1.0))
    transition = replay.Transition(obs, action, np.zeros(shape, np.float32), obs,
                                   np.zeros(shape, bool))
    copy = jax.tree.map(jnp.copy, state)  # learn donates its state
    jax.block_until_ready(compiled.learn(copy, transition, np.int32(config.learning_starts)))
    eval_obs = np.zeros((config.seeds, config.eval_episodes, compiled.obs_shape[0]),
                        np.float32)
    jax.block_until_ready(compiled.greedy(state.agent.params, eval_obs, eval_keys, 0))


def _true_next_obs(next_obs: np.ndarray, info: dict) -> np.ndarray:
    """The next observations with each finished episode's final one in place of its reset one."""
    true_next = next_obs.copy()
    for i in np.flatnonzero(info.get("_final_obs", ())):
        true_next[i] = np.asarray(info["final_obs"][i], np.float32).reshape(-1)
    return true_next


def _train_period(compiled: _Compiled, envs, runners: HostRunners, config: Config,
                  period: int, action_start: int) -> tuple[HostRunners, StepRecord,
                                                            UpdateMetrics]:
    """`eval_every` environment steps of every seed (eval_every / N vector steps):
    (runners, records [S, eval_every], metrics [S, eval_every, ...])."""
    num_seeds, num_envs = config.seeds, config.envs_per_seed
    state, obs, episodes = runners.state, runners.obs, runners.episode
    per_period = config.eval_every // num_envs
    records, metrics = [], []
    for vector_step in range(period * per_period, (period + 1) * per_period):
        t = vector_step * num_envs
        keys, action, took_short, differed = compiled.act(
            state.key, state.agent.params, obs, np.float32(epsilon_at(config, t)))
        action, took_short, differed = jax.device_get((action, took_short, differed))
        next_obs, reward, terminated, truncated, info = envs.step(
            action.reshape(-1) + action_start)
        shape = (num_seeds, num_envs)
        flat_next = _flat(next_obs, num_seeds * num_envs)
        true_next = _true_next_obs(flat_next, info).reshape(*shape, -1)
        next_obs = flat_next.reshape(*shape, -1)
        reward = np.asarray(reward, np.float32).reshape(shape)
        terminated, truncated = terminated.reshape(shape), truncated.reshape(shape)
        transition = replay.Transition(obs, action, reward, true_next,
                                       terminated | (truncated & config.truncation_is_termination))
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

    def per_transition(column):  # [S, V, N, ...] -> [S, V * N, ...]
        x = np.stack(column, axis=1)
        return x.reshape(num_seeds, -1, *x.shape[3:])

    steps = StepRecord(*(per_transition(column) for column in zip(*records, strict=True)))
    packed = per_transition(jax.device_get(metrics))  # [S, eval_every, 3H + 2]
    return (HostRunners(state, obs, episodes, runners.envs), steps,
            _unpack(packed, config.num_horizons))


def _zero_episodes(shape: tuple[int, ...]) -> _Episodes:
    return _Episodes(np.zeros(shape, np.float32), *(np.zeros(shape, np.int32) for _ in range(3)))


def templates(config: Config) -> tuple[HostRunners, PeriodOutput]:
    """Shapes and dtypes of a host run's `HostRunners` and of one `PeriodOutput` (to check a
    checkpoint against)."""
    num_actions, obs_shape = inspect_env(config)
    compiled = _compiled(config, num_actions, obs_shape)
    state = jax.eval_shape(compiled.init, seed_keys(config))
    shape = (config.seeds, config.envs_per_seed)

    def like(shape, dtype):
        return jax.ShapeDtypeStruct(shape, np.dtype(dtype))

    episodes = _Episodes(like(shape, np.float32), *(like(shape, np.int32) for _ in range(3)))
    runners = HostRunners(state, like((*shape, obs_shape[0]), np.float32), episodes)
    per_step = (config.seeds, config.eval_every)
    steps = StepRecord(like(per_step, bool), like(per_step, bool), like(per_step, np.float32),
                       like(per_step, np.int32), like(per_step, np.float32),
                       like(per_step, np.float32), like(per_step, bool), like(per_step, bool))
    h = config.num_horizons
    metrics = UpdateMetrics(like(per_step, bool), *(like((*per_step, h), np.float32)
                                                    for _ in range(2)),
                            like(per_step, np.float32), like((*per_step, h), np.float32))
    evals = (config.seeds, config.eval_episodes)
    return runners, PeriodOutput(steps, metrics, like(evals, np.float32), like(evals, np.int32))


def run_host(config: Config, *, observers: Sequence[Any] = (),
             start_from: Checkpoint | None = None) -> tuple[TrainOutput, dict]:
    """Train every seed of a `gymnasium:` config; the same output and timings as run_periods.

    `observers` are called after each evaluation period as `observe(periods_done, output,
    runners)` with the period's numpy `PeriodOutput` and the `HostRunners` (see
    api.PeriodObserver). `start_from` (a checkpoint.Checkpoint of a host run) continues it
    after its finished periods, so that the joined run is the uninterrupted one.
    """
    num_actions, obs_shape = inspect_env(config)
    num_seeds, num_envs = config.seeds, config.envs_per_seed
    eval_envs = _vector_env(config, num_seeds * config.eval_episodes)
    compiled = _compiled(config, num_actions, obs_shape)

    start = time.perf_counter()
    keys = seed_keys(config)
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1 << 30))(keys)
    state = compiled.init(keys) if start_from is None else start_from.runners.state
    _warm_up(compiled, state, eval_keys, config)
    compile_seconds = time.perf_counter() - start

    start = time.perf_counter()
    if start_from is None:
        envs = _vector_env(config, num_seeds * num_envs)
        obs, _ = envs.reset(seed=env_seeds(config))
        runners = HostRunners(state, _flat(obs, num_seeds * num_envs).reshape(
            num_seeds, num_envs, -1), _zero_episodes((num_seeds, num_envs)))
        outputs = []
    else:
        envs = _vector_env(config, 0, unpickle_envs(start_from.host_envs, config))
        saved = jax.tree.map(np.asarray, start_from.runners.replace(state=None))
        runners = HostRunners(state, saved.obs, saved.episode)
        outputs = list(start_from.outputs)
    runners = runners.replace(envs=tuple(envs.envs))
    action_start = int(envs.single_action_space.start)
    try:
        for period in range(len(outputs), config.num_evals):
            runners, steps, metrics = _train_period(compiled, envs, runners, config, period,
                                                    action_start)
            returns, lengths = _evaluate(compiled, eval_envs, runners.state.agent.params,
                                         eval_keys, config, period, action_start)
            outputs.append(PeriodOutput(steps, metrics, returns, lengths))
            for observe in observers:
                observe(period + 1, outputs[-1], runners)
    finally:
        envs.close()
        eval_envs.close()
    runners = jax.block_until_ready(runners.replace(envs=()))
    run_seconds = time.perf_counter() - start
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *outputs)
    return join_periods(stacked, runners), {"compile_seconds": compile_seconds,
                                            "run_seconds": run_seconds}
