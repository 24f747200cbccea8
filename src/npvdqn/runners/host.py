"""The host runner: any Gymnasium environment steps on the host, the agent is compiled.

`--env gymnasium:ID` runs `gymnasium.make(ID)` (Discrete actions, Box observations) in one
`gymnasium.vector.SyncVectorEnv` of `seeds × envs_per_seed` environments, so all seeds step
together. Per vector step the Python loop makes two compiled calls, both batched over seeds and
their environments, built from the one training step of `npvdqn.runners.step`: `act`, then
(after Gymnasium has stepped) `observe` — store the N = envs_per_seed transitions of each seed
and update their episodes, then, for each of the N environment steps they count for, maybe one
gradient step and maybe a target copy. With N = 1 this is the compiled runner's step, keys
included, so a deterministic environment gives the same run in both runners (tested on the
patrol gridworld). `steps` counts transitions, so N environments per seed give the same number
of gradient steps per transition (replay ratio) as one; ε is that of the vector step's first
transition, and the N environments of a seed draw their action keys one after another.
Records are kept per transition in the order (vector step, environment), so `episodes.csv`
lists episodes as they end, `step` counting the seed's transitions so far.

Environment j of seed s is seeded with s for j = 0 (so seed s's first environment is the same
for any N) and with a number drawn from `SeedSequence((s, j))` otherwise. Termination and
truncation are stored exactly as Gymnasium reports them, and the stored next observation of an
episode's last step is its true final observation (the vector env runs in SAME_STEP autoreset
mode and reports it in `info["final_obs"]`); only termination cuts the bootstrap.

A host run is checkpointed like a compiled one (`HostRunners`: the compiled state, episode
totals and current observations; the environments themselves are pickled, random generators
and all, so a resumed run continues exactly when the env pickles faithfully, as Gymnasium's own
environments do). An env that cannot be pickled is reported once when a checkpoint is saved.

Greedy evaluation (ε = 0, NPV keeps its selector) runs every `eval_every` steps on separate
vector envs, `eval_episodes` per seed, reset with seeds from (seed, evaluation index), the
selector's keys drawn as in the compiled runner (`npvdqn.runners.greedy`); an evaluation
episode is cut after the env's `max_episode_steps` (10,000 if it has none).
"""

from __future__ import annotations

import functools
import pickle
import time
import warnings
from collections.abc import Sequence
from typing import Any

import flax.struct
import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from npvdqn.config import Config
from npvdqn.core.agent import make_agent
from npvdqn.core.schedules import epsilon_at
from npvdqn.envs.gymnasium_wrapper import make_quietly
from npvdqn.envs.registry import GYMNASIUM_PREFIX
from npvdqn.errors import CheckpointError, ConfigError
from npvdqn.runners.base import (
    PeriodObserver,
    PeriodOutput,
    Spaces,
    TrainOutput,
    eval_period_keys,
    seed_keys,
    stack_periods,
)
from npvdqn.runners.greedy import GreedyCarry, greedy_action, split_reset_key
from npvdqn.runners.step import Action, EpisodeStats, Learner, make_step, zero_episode

SUPPORTED = "supported: Discrete actions and Box observations (vectors, or 2-D arrays, flattened)"
EVAL_STEP_CAP = 10_000


@flax.struct.dataclass
class HostRunners:
    """A host run between two vector steps: what a checkpoint needs besides the envs' pickle.

    `envs` (not a pytree leaf) are the live Gymnasium environments, seed-major, so that an
    observer (the checkpointer) can pickle them; it is empty in templates and finished runs.
    """

    learner: Learner  # [S]
    episode: EpisodeStats  # [S, N]
    obs: jax.Array  # [S, N, D] float32
    envs: tuple = flax.struct.field(pytree_node=False, default=())


def env_id(config: Config) -> str:
    return config.env.removeprefix(GYMNASIUM_PREFIX)


def spaces(config: Config) -> Spaces:
    """The config's Gymnasium env's spaces; ConfigError if it cannot be made or its spaces are
    not supported."""
    try:
        env = make_quietly(env_id(config))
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
    try:
        return pickle.dumps(list(runners.envs))
    except Exception as error:  # pickle raises many types (TypeError, PicklingError, ...)
        raise CheckpointError(f"the environments cannot be pickled ({error})") from error


def unpickle_envs(data: bytes, config: Config) -> list[gymnasium.Env]:
    """Environments saved by `pickle_envs`, their number checked against the config (the
    vector env they go into checks that their spaces agree)."""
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


@functools.lru_cache(maxsize=8)
def _compiled(config: Config, found: Spaces) -> _Compiled:
    """The run's compiled functions, shared by runs of the same config (a second run of it
    does not trace and compile again)."""
    return _Compiled(config, found)


class _Compiled:
    """The batched compiled functions of a host run (every array has leading axes [S] or
    [S, N]: seeds, and environments per seed)."""

    def __init__(self, config: Config, found: Spaces):
        agent = make_agent(config, found.num_actions)
        step = make_step(config, agent, found.obs_shape)
        self.obs_shape = found.obs_shape

        def init(keys) -> Learner:
            return jax.vmap(lambda key: step.init(key)[0])(keys)  # the env key goes unused

        def act_seed(learner: Learner, obs, epsilon) -> tuple[Learner, Action]:
            """One seed's actions for its N observations [N, D], drawn one after another."""
            def one(learner, obs_j):
                learner, action, _ = step.act(learner, obs_j, epsilon)  # env keys unused
                return learner, action
            return jax.lax.scan(one, learner, obs)

        def observe_seed(learner: Learner, episode, obs, action, reward, next_obs, terminated,
                         truncated):
            """One seed's N transitions [N, ...] into its buffer, in environment order."""
            def one(learner, transition):
                episode_j, *rest = transition
                learner, episode_j, record = step.observe(learner, episode_j, *rest)
                return learner, (episode_j, record)
            learner, (episode, records) = jax.lax.scan(
                one, learner, (episode, obs, action, reward, next_obs, terminated, truncated))
            return learner, episode, records

        def observe(learners, episodes, obs, action, reward, next_obs, terminated, truncated,
                    step_index):
            """Store every seed's N transitions of environment steps t … t + N − 1, then learn
            and copy targets after each of them, as the compiled runner does."""
            learners, episodes, records = jax.vmap(observe_seed)(
                learners, episodes, obs, action, reward, next_obs, terminated, truncated)
            learners, metrics = jax.lax.scan(
                step.update, learners, step_index + jnp.arange(obs.shape[1], dtype=jnp.int32))
            metrics = jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1), metrics)  # [N, S] -> [S, N]
            return learners, episodes, (records, metrics)

        def observe_packed(*args):
            """`observe` with the step's records and metrics as one float32 vector, so the
            host keeps one array per step (the tree comes back with `self.unpack`)."""
            learners, episodes, outputs = observe(*args)
            return learners, episodes, ravel_pytree(outputs)[0]

        def greedy(params, keys, obs):
            """Greedy actions [S, E] for evaluation observations [S, E, D]."""
            def per_seed(p, k, o):
                key, action, _ = jax.vmap(functools.partial(greedy_action, agent.act),
                                          in_axes=(None, 0, 0))(p, k, o)
                return key, action
            return jax.vmap(per_seed)(params, keys, obs)

        self.init = jax.jit(init)
        self.act = jax.jit(jax.vmap(act_seed, in_axes=(0, 0, None)))
        self.observe_tree = observe
        self.observe = jax.jit(observe_packed, donate_argnums=(0, 1))
        self.greedy = jax.jit(greedy)
        self._unravel_rows = None  # packed rows [V, F] -> the step outputs' tree (unpack)

    def unpack(self, packed: list[jax.Array], example_args) -> tuple:
        """A period's packed step outputs [V] as (records, metrics) [S, V * N, ...] numpy."""
        if self._unravel_rows is None:  # the shapes are the config's: build it once
            template = jax.eval_shape(self.observe_tree, *example_args)[2]
            zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), template)
            self._unravel_rows = jax.jit(jax.vmap(ravel_pytree(zeros)[1]))
        rows = np.stack(jax.device_get(packed))  # [V, F]
        stacked = jax.device_get(self._unravel_rows(rows))  # [V, S, N, ...]

        def per_transition(x):  # [V, S, N, ...] -> [S, V * N, ...]
            x = np.moveaxis(x, 0, 1)
            return x.reshape(x.shape[0], -1, *x.shape[3:])

        return jax.tree.map(per_transition, stacked)


class HostRunner:
    """`gymnasium:` environments (see the module docstring)."""

    def __init__(self, config: Config):
        self.config = config
        self.spaces = spaces(config)  # ConfigError before any training
        self._warned = False

    def _compiled(self) -> _Compiled:
        return _compiled(self.config, self.spaces)

    def _example(self, learners: Learner) -> tuple:
        """Arguments of the right shapes for `observe` (to compile it, or read its outputs)."""
        shape = (self.config.seeds, self.config.envs_per_seed)
        obs = np.zeros((*shape, self.spaces.obs_shape[0]), np.float32)
        zeros = np.zeros(shape, np.float32)
        action = Action(np.zeros(shape, np.int32), np.zeros(shape, np.int32), np.zeros(shape, bool))
        episodes = _zero_episodes(shape)
        return (learners, episodes, obs, action, zeros, obs, np.zeros(shape, bool),
                np.zeros(shape, bool), np.int32(0))

    def templates(self) -> tuple[HostRunners, PeriodOutput]:
        config, compiled = self.config, self._compiled()
        learners = jax.eval_shape(compiled.init, seed_keys(config))
        args = self._example(learners)
        _, episodes, (records, metrics) = jax.eval_shape(compiled.observe_tree, *args)
        runners = HostRunners(learners, episodes, jax.ShapeDtypeStruct(args[2].shape, np.float32))

        def per_period(x):  # [S, N, ...] -> [S, eval_every, ...]
            return jax.ShapeDtypeStruct((config.seeds, config.eval_every, *x.shape[2:]), x.dtype)

        evals = (config.seeds, config.eval_episodes)
        return runners, PeriodOutput(jax.tree.map(per_period, records),
                                     jax.tree.map(per_period, metrics),
                                     jax.ShapeDtypeStruct(evals, np.float32),
                                     jax.ShapeDtypeStruct(evals, np.int32))

    def saved_state(self, runners: HostRunners) -> tuple[HostRunners, bytes | None]:
        """The arrays, and the pickled envs (None, warned once, if they do not pickle: the
        agent is still saved, for eval and load_agent, but the run cannot resume)."""
        try:
            envs = pickle_envs(runners)
        except CheckpointError as error:
            if not self._warned:
                warnings.warn(f"{error}: the checkpoints hold the agent but cannot resume the "
                              "run", stacklevel=3)
                self._warned = True
            envs = None
        return runners.replace(envs=()), envs

    def run(self, *, observers: Sequence[PeriodObserver] = (),
            start_from: Any = None) -> tuple[TrainOutput, dict]:
        config, compiled = self.config, self._compiled()
        num_seeds, num_envs = config.seeds, config.envs_per_seed
        eval_envs = _vector_env(config, num_seeds * config.eval_episodes)
        start = time.perf_counter()
        keys = seed_keys(config)
        learners = compiled.init(keys) if start_from is None else start_from.runners.learner
        self._warm_up(compiled, learners)
        compile_seconds = time.perf_counter() - start

        start = time.perf_counter()
        if start_from is None:
            envs = _vector_env(config, num_seeds * num_envs)
            obs, _ = envs.reset(seed=env_seeds(config))
            runners = HostRunners(learners, _zero_episodes((num_seeds, num_envs)),
                                  _flat(obs, num_seeds * num_envs).reshape(
                                      num_seeds, num_envs, -1))
            outputs = []
        else:
            envs = _vector_env(config, 0, unpickle_envs(start_from.host_envs, config))
            runners = start_from.runners.replace(obs=np.asarray(start_from.runners.obs))
            outputs = list(start_from.outputs)
        runners = runners.replace(envs=tuple(envs.envs))
        try:
            for period in range(len(outputs), config.num_evals):
                runners, steps, metrics = self._train_period(compiled, envs, runners, period)
                returns, lengths = self._evaluate(compiled, eval_envs,
                                                  runners.learner.agent.params, keys, period)
                outputs.append(PeriodOutput(steps, metrics, returns, lengths))
                for observe in observers:
                    observe(period + 1, outputs[-1], runners)
        finally:
            envs.close()
            eval_envs.close()
        runners = jax.block_until_ready(runners.replace(envs=()))
        run_seconds = time.perf_counter() - start
        return stack_periods(outputs, runners), {"compile_seconds": compile_seconds,
                                                 "run_seconds": run_seconds}

    def _warm_up(self, compiled: _Compiled, learners: Learner) -> None:
        """Compile the step functions before the clock of the run starts; changes no state."""
        args = self._example(jax.tree.map(jnp.copy, learners))  # observe donates its state
        _, action = compiled.act(args[0], args[2], np.float32(1.0))
        jax.block_until_ready(compiled.observe(*args))
        eval_shape = (self.config.seeds, self.config.eval_episodes)
        eval_keys = jnp.broadcast_to(jax.random.key(0), eval_shape)
        eval_obs = np.zeros((*eval_shape, self.spaces.obs_shape[0]), np.float32)
        jax.block_until_ready(compiled.greedy(learners.agent.params, eval_keys, eval_obs))

    def _train_period(self, compiled: _Compiled, envs, runners: HostRunners, period: int):
        """`eval_every` environment steps of every seed (eval_every / N vector steps):
        (runners, records [S, eval_every], metrics [S, eval_every, ...])."""
        config = self.config
        num_seeds, num_envs = config.seeds, config.envs_per_seed
        shape = (num_seeds, num_envs)
        learners, episodes, obs = runners.learner, runners.episode, runners.obs
        per_period = config.eval_every // num_envs
        packed = []
        for vector_step in range(period * per_period, (period + 1) * per_period):
            t = vector_step * num_envs
            learners, action = compiled.act(learners, obs, np.float32(epsilon_at(config, t)))
            env_action = np.asarray(action.action).reshape(-1) + self.spaces.action_start
            next_obs, reward, terminated, truncated, info = envs.step(env_action)
            flat_next = _flat(next_obs, num_seeds * num_envs)
            true_next = _true_next_obs(flat_next, info).reshape(*shape, -1)
            learners, episodes, step_out = compiled.observe(
                learners, episodes, obs, action, np.asarray(reward, np.float32).reshape(shape),
                true_next, terminated.reshape(shape), truncated.reshape(shape), np.int32(t))
            packed.append(step_out)
            obs = flat_next.reshape(*shape, -1)
        steps, metrics = compiled.unpack(packed, self._example(learners))
        return runners.replace(learner=learners, episode=episodes, obs=obs), steps, metrics

    def _evaluate(self, compiled: _Compiled, envs, params, keys, period: int
                  ) -> tuple[np.ndarray, np.ndarray]:
        """`eval_episodes` greedy episodes per seed, all at once: returns and lengths [S, E]."""
        config = self.config
        shape = (config.seeds, config.eval_episodes)
        resets = [int(x) for s in config.seed_list
                  for x in np.random.SeedSequence((s, period)).generate_state(shape[1])]
        episode_keys = jax.vmap(lambda k: jax.random.split(k, shape[1]))(
            eval_period_keys(keys, period))
        returns, lengths = _play(envs, resets, _greedy_policy(
            lambda k, o: compiled.greedy(params, k, o.reshape(*shape, -1)), episode_keys),
            self.spaces.action_start)
        return returns.reshape(shape), lengths.reshape(shape)

    def greedy_episodes(self, params, *, episodes: int, seed: int
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Returns and lengths of `episodes` greedy episodes of one seed's `params` on the host,
        all at once; resets seeded from `seed`, selector keys as in the compiled runner."""
        compiled = self._compiled()
        envs = _vector_env(self.config, episodes)
        resets = [int(x) for x in np.random.SeedSequence(seed).generate_state(episodes)]
        batched = jax.tree.map(lambda x: x[None], params)
        keys = jax.random.split(jax.random.key(seed), episodes)[None]

        def act(k, o):
            k, action = compiled.greedy(batched, k, o[None])
            return k, action[0]

        try:
            return _play(envs, resets, _greedy_policy(act, keys), self.spaces.action_start)
        finally:
            envs.close()

    def greedy_rollout(self, params, *, seed: int) -> GreedyCarry:
        """Refused: a Gymnasium environment's state is not an array the runner can record."""
        raise ConfigError("env", self.config.env, "only JAX environments record their states "
                          "(render needs a JAX env such as gridworld or cartpole)")


def _greedy_policy(greedy, episode_keys):
    """`obs -> actions` that draws each episode's keys as `npvdqn.runners.greedy` does:
    `greedy(keys, obs) -> (keys, actions)` from the episodes' keys after their reset split."""
    keys = jax.vmap(jax.vmap(lambda k: split_reset_key(k)[1]))(episode_keys)

    def policy(obs):
        nonlocal keys
        keys, actions = greedy(keys, obs)
        return actions

    return policy


def _zero_episodes(shape: tuple[int, ...]) -> EpisodeStats:
    return jax.tree.map(lambda x: jnp.broadcast_to(x, shape), zero_episode())


def _step_cap(envs: gymnasium.vector.SyncVectorEnv) -> int:
    """The env's `max_episode_steps`, else EVAL_STEP_CAP: where a greedy episode is cut."""
    spec = envs.envs[0].spec
    return spec.max_episode_steps if spec and spec.max_episode_steps else EVAL_STEP_CAP


def _play(envs: gymnasium.vector.SyncVectorEnv, resets: list[int], policy,
          action_start: int) -> tuple[np.ndarray, np.ndarray]:
    """One greedy episode in each of the vector env's envs, all at once, reset with `resets`;
    `policy(flat_obs [E, D])` gives the agent's actions. Returns and lengths [E]."""
    num_envs = len(resets)
    obs, _ = envs.reset(seed=resets)
    returns = np.zeros(num_envs, np.float32)
    lengths = np.zeros(num_envs, np.int32)
    running = np.ones(num_envs, bool)
    for _ in range(_step_cap(envs)):
        action = np.asarray(policy(_flat(obs, num_envs))).reshape(-1)
        obs, reward, terminated, truncated, _ = envs.step(action + action_start)
        returns += np.where(running, reward, 0).astype(np.float32)
        lengths += running
        running &= ~(terminated | truncated)
        if not running.any():
            break
    return returns, lengths


def _true_next_obs(next_obs: np.ndarray, info: dict) -> np.ndarray:
    """The next observations with each finished episode's final one in place of its reset one."""
    true_next = next_obs.copy()
    for i in np.flatnonzero(info.get("_final_obs", ())):
        true_next[i] = np.asarray(info["final_obs"][i], np.float32).reshape(-1)
    return true_next
