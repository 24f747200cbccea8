"""The replay memory: a fixed-size ring buffer of arrays (one per seed under vmap), sampled
uniformly, as n-step windows, or in proportion to priorities; `make_sampler(config)` picks the
config's way of drawing a minibatch (and of updating priorities after it) once.

The next observation is stored with each transition, so the true final observation of a
truncated episode is kept (the environment's reset observation never leaks into a target);
`truncated` is stored too, so that an n-step window knows where an episode was cut.

Prioritized replay is Schaul et al. (2016)'s proportional variant, inside the compiled program:
P(i) = pᵢ / Σ p with pᵢ = (|δᵢ| + PRIORITY_EPS)^α, new transitions at the largest priority seen
so far, importance weights wᵢ = (N P(i))^(−β) / maxⱼ wⱼ (N the transitions that can be drawn,
the maximum over the sampled minibatch, as Dopamine does, so that weights only scale an update
down and the largest in each batch is 1). Chosen after a first measurement with the maximum
over the whole memory (OpenAI Baselines' reading): there one transition with a near-zero TD
error made every other weight tiny, in effect dividing the learning rate (gridworld, 10 seeds
x 100k steps: −1205.6, one seed stuck at −3001; both numbers are in the closing note of the
session that made the choice). It is written here rather than taken
from a library: flashbax's prioritised buffer (the JAX one that runs inside a compiled loop)
would replace this buffer's layout with its own trajectory layout and sum tree, made for
memories of millions; at this memory's size (10,000 by default) a cumulative sum over the
priorities and a `searchsorted` are a few lines.

They are not exact, though: in float32 the cumulative sum rounds, each of its entries in its own
order (on the CPU an entry can even be below the one before it, and the last one below the
plain sum that scales the draws), so a draw could land on a slot of zero mass, one that cannot
start a window. Its weight was then (0)^(−β) = ∞ and the minibatch's weights ∞/∞: NaN, and
the run diverged (about one seed in ten over 200,000 steps of Rainbow on MountainCar, and 3
of the 15 FrozenLake runs of study 3's tuning and pilot with an update every step).
`slots_of` sends such a draw to the nearest slot before it that has mass; a draw that lands on
a slot with mass keeps it, so a run that never drew a zero-mass slot is bit for bit what it
was before this was fixed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from npvdqn.config import Config

PRIORITY_EPS = 1e-6  # added to |δ| so that no transition's priority is 0


@flax.struct.dataclass
class Transition:
    obs: jax.Array  # [..., D]
    action: jax.Array  # [...] int32
    reward: jax.Array  # [...] float32
    next_obs: jax.Array  # [..., D]
    terminated: jax.Array  # [...] bool: cuts the bootstrap (a true termination)
    truncated: jax.Array  # [...] bool: the episode was cut here by a time limit


class Window(flax.struct.PyTreeNode):
    """n consecutive transitions from a start, what an n-step target needs ([B, n, ...])."""

    obs: jax.Array  # [B, D]: the start's observation
    action: jax.Array  # [B]: the start's action
    reward: jax.Array  # [B, n]
    terminated: jax.Array  # [B, n]
    truncated: jax.Array  # [B, n]
    next_obs: jax.Array  # [B, n, D]


@flax.struct.dataclass
class ReplayBuffer:
    data: Transition  # every leaf has a leading capacity axis
    position: jax.Array  # int32: the slot the next transition goes into
    size: jax.Array  # int32: the number of slots filled
    priority: jax.Array | None = None  # [capacity] float32 pᵢ (prioritized replay only)
    max_priority: jax.Array | None = None  # float32: what a new transition gets


def init_buffer(capacity: int, obs_shape: tuple[int, ...], *,
                prioritized: bool = False) -> ReplayBuffer:
    data = Transition(
        obs=jnp.zeros((capacity, *obs_shape), jnp.float32),
        action=jnp.zeros((capacity,), jnp.int32),
        reward=jnp.zeros((capacity,), jnp.float32),
        next_obs=jnp.zeros((capacity, *obs_shape), jnp.float32),
        terminated=jnp.zeros((capacity,), bool),
        truncated=jnp.zeros((capacity,), bool),
    )
    if not prioritized:
        return ReplayBuffer(data, jnp.int32(0), jnp.int32(0))
    return ReplayBuffer(data, jnp.int32(0), jnp.int32(0), jnp.zeros((capacity,), jnp.float32),
                        jnp.float32(1.0))


def capacity_of(buffer: ReplayBuffer) -> int:
    return buffer.data.action.shape[0]


def add(buffer: ReplayBuffer, transition: Transition) -> ReplayBuffer:
    """Write one transition at the ring position, overwriting the oldest when full."""
    capacity = capacity_of(buffer)
    data = jax.tree.map(lambda store, x: store.at[buffer.position].set(x), buffer.data, transition)
    priority = (None if buffer.priority is None
                else buffer.priority.at[buffer.position].set(buffer.max_priority))
    return buffer.replace(
        data=data,
        position=(buffer.position + 1) % capacity,
        size=jnp.minimum(buffer.size + 1, capacity),
        priority=priority,
    )


def sample_uniform(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """Uniformly sample `batch_size` stored transitions, with replacement."""
    index = jax.random.randint(key, (batch_size,), 0, buffer.size)
    return jax.tree.map(lambda store: store[index], buffer.data)


def startable(buffer: ReplayBuffer, n: int) -> jax.Array:
    """[capacity] bool: the slots an n-step window may start at — filled, and followed by the
    n − 1 transitions after it (the newest n − 1 cannot start one yet)."""
    capacity = capacity_of(buffer)
    age = (buffer.position - 1 - jnp.arange(capacity)) % capacity  # 0: the newest
    return (age < buffer.size) & (age >= n - 1)


def sample_uniform_starts(buffer: ReplayBuffer, key: jax.Array, batch_size: int, n: int
                          ) -> jax.Array:
    """`batch_size` start slots [B], uniform over those that can start an n-step window."""
    capacity = capacity_of(buffer)
    count = jnp.maximum(buffer.size - (n - 1), 1)
    newest_first = jax.random.randint(key, (batch_size,), 0, count) + (n - 1)  # an age
    return (buffer.position - 1 - newest_first) % capacity


def sample_prioritized(buffer: ReplayBuffer, key: jax.Array, batch_size: int, n: int,
                       beta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Start slots [B] drawn with probability P(i) ∝ pᵢ over the startable slots, and their
    importance weights [B] (see the module docstring)."""
    can_start = startable(buffer, n)
    mass = jnp.where(can_start, buffer.priority, 0.0)
    total = mass.sum()
    cumulative = jnp.cumsum(mass)
    draws = jax.random.uniform(key, (batch_size,)) * total
    index = slots_of(draws, mass, cumulative)
    count = jnp.maximum(can_start.sum(), 1)
    weights = (count * mass[index] / total) ** (-beta)
    return index, weights / weights.max()


def slots_of(draws: jax.Array, mass: jax.Array, cumulative: jax.Array) -> jax.Array:
    """The slot [B] each draw [B] falls in, by the cumulative sum of `mass` [C]: the first slot
    whose cumulative sum is above it (the last slot for a draw past them all); a draw that
    float rounding put on a slot of zero mass goes to the nearest slot before it with mass
    (the first slot with mass if none is before it). With no mass anywhere, the first rule's
    slot."""
    capacity = mass.shape[0]
    index = jnp.minimum(jnp.searchsorted(cumulative, draws, side="right"), capacity - 1)
    has_mass = mass > 0
    last_with_mass = jax.lax.cummax(jnp.where(has_mass, jnp.arange(capacity), -1))[index]
    nearest = jnp.where(last_with_mass >= 0, last_with_mass, jnp.argmax(has_mass))
    return jnp.where(has_mass[index] | ~has_mass.any(), index, nearest)


def gather_windows(buffer: ReplayBuffer, starts: jax.Array, n: int) -> Window:
    """The n-step windows [B, n] that start at slots `starts` [B]."""
    slots = (starts[:, None] + jnp.arange(n)) % capacity_of(buffer)  # [B, n]
    data = buffer.data
    return Window(data.obs[starts], data.action[starts], data.reward[slots],
                  data.terminated[slots], data.truncated[slots], data.next_obs[slots])


def as_window(batch: Transition) -> Window:
    """One-step transitions [B] as windows of length 1."""
    return Window(batch.obs, batch.action, batch.reward[:, None], batch.terminated[:, None],
                  batch.truncated[:, None], batch.next_obs[:, None])


def update_priorities(buffer: ReplayBuffer, index: jax.Array, td_abs: jax.Array, *,
                      alpha: float) -> ReplayBuffer:
    """pᵢ = (|δᵢ| + PRIORITY_EPS)^α at the sampled slots; the largest so far is kept for new
    transitions."""
    new = (td_abs + PRIORITY_EPS) ** alpha
    return buffer.replace(priority=buffer.priority.at[index].set(new),
                          max_priority=jnp.maximum(buffer.max_priority, new.max()))


# Whose |TD error| [H, B] sets a transition's priority (config.per_priority), to [B].
PRIORITY_OF: dict[str, Callable[[jax.Array], jax.Array]] = {
    "long": lambda td_abs: td_abs[0],
    "max": lambda td_abs: td_abs.max(axis=0),
    "mean": lambda td_abs: td_abs.mean(axis=0),
}


def per_beta_at(step: jax.Array, *, beta_start: float, steps: int) -> jax.Array:
    """Prioritized replay's importance exponent β after step `step` of `steps`: from
    `beta_start` linearly up to 1 at the run's end, then 1."""
    return beta_start + (1.0 - beta_start) * jnp.minimum(1.0, step / steps)


class Drawn(NamedTuple):
    """One minibatch from the memory."""

    batch: Transition | Window  # [B] transitions (1-step), or [B, n] windows
    weights: jax.Array | None  # [B] importance weights (prioritized replay), else None
    starts: jax.Array | None  # [B] the slots drawn (windows, prioritized), else None


class Sampler(NamedTuple):
    """The config's way of drawing minibatches (`make_sampler`)."""

    sample: Callable[[ReplayBuffer, jax.Array, jax.Array], Drawn]  # (buffer, key, step)
    # (buffer, what was drawn, |TD error| [H, B]) -> buffer with its priorities updated
    reprioritize: Callable[[ReplayBuffer, Drawn, jax.Array], ReplayBuffer]


def make_sampler(config: Config) -> Sampler:
    """Uniform 1-step transitions (DQN's), uniform n-step windows (config.n_step > 1), or
    windows (1-step ones as transitions) drawn by priority with importance weights
    (config.per), β rising linearly from per_beta to 1 over the run; chosen once."""
    batch_size, n = config.batch_size, config.n_step
    priority_of = PRIORITY_OF[config.per_priority]

    def uniform(buffer, key, step) -> Drawn:
        return Drawn(sample_uniform(buffer, key, batch_size), None, None)

    def windows(buffer, key, step) -> Drawn:
        starts = sample_uniform_starts(buffer, key, batch_size, n)
        return Drawn(gather_windows(buffer, starts, n), None, starts)

    def prioritized(buffer, key, step) -> Drawn:
        beta = per_beta_at(step, beta_start=config.per_beta, steps=config.steps)
        starts, weights = sample_prioritized(buffer, key, batch_size, n, beta)
        if n == 1:
            return Drawn(jax.tree.map(lambda x: x[starts], buffer.data), weights, starts)
        return Drawn(gather_windows(buffer, starts, n), weights, starts)

    def keep_priorities(buffer, drawn, td_abs) -> ReplayBuffer:
        return buffer

    def reprioritize(buffer, drawn, td_abs) -> ReplayBuffer:
        return update_priorities(buffer, drawn.starts, priority_of(td_abs),
                                 alpha=config.per_alpha)

    if config.per:
        return Sampler(prioritized, reprioritize)
    return Sampler(windows if n > 1 else uniform, keep_priorities)
