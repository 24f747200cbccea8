"""The replay memory: a fixed-size ring buffer of arrays (one per seed under vmap), sampled
uniformly, as n-step windows, or in proportion to priorities.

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
priorities and a `searchsorted` are exact and a few lines.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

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


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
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
    index = jnp.searchsorted(cumulative, draws, side="right")
    index = jnp.minimum(index, capacity_of(buffer) - 1)
    count = jnp.maximum(can_start.sum(), 1)
    weights = (count * mass[index] / total) ** (-beta)
    return index, weights / weights.max()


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
