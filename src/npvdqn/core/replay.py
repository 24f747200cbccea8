"""A uniform replay memory as a fixed-size ring buffer of arrays (one per seed under vmap).

The next observation is stored with each transition, so the true final observation of a
truncated episode is kept (the environment's reset observation never leaks into a target).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class Transition:
    obs: jax.Array  # [..., D]
    action: jax.Array  # [...] int32
    reward: jax.Array  # [...] float32
    next_obs: jax.Array  # [..., D]
    terminated: jax.Array  # [...] bool: a true termination; truncations are stored as False


@flax.struct.dataclass
class ReplayBuffer:
    data: Transition  # every leaf has a leading capacity axis
    position: jax.Array  # int32: the slot the next transition goes into
    size: jax.Array  # int32: the number of slots filled


def init_buffer(capacity: int, obs_shape: tuple[int, ...]) -> ReplayBuffer:
    data = Transition(
        obs=jnp.zeros((capacity, *obs_shape), jnp.float32),
        action=jnp.zeros((capacity,), jnp.int32),
        reward=jnp.zeros((capacity,), jnp.float32),
        next_obs=jnp.zeros((capacity, *obs_shape), jnp.float32),
        terminated=jnp.zeros((capacity,), bool),
    )
    return ReplayBuffer(data, jnp.int32(0), jnp.int32(0))


def add(buffer: ReplayBuffer, transition: Transition) -> ReplayBuffer:
    """Write one transition at the ring position, overwriting the oldest when full."""
    capacity = buffer.data.action.shape[0]
    data = jax.tree.map(lambda store, x: store.at[buffer.position].set(x), buffer.data, transition)
    return ReplayBuffer(
        data,
        position=(buffer.position + 1) % capacity,
        size=jnp.minimum(buffer.size + 1, capacity),
    )


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """Uniformly sample `batch_size` stored transitions, with replacement."""
    index = jax.random.randint(key, (batch_size,), 0, buffer.size)
    return jax.tree.map(lambda store: store[index], buffer.data)
