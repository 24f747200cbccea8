"""CartPole as a pure JAX environment, matching Gymnasium's ``CartPole-v1`` step for step.

The dynamics, thresholds, reward and time limit are those of
``gymnasium.make("CartPole-v1")`` (Euler integration, +1 on every step including the one that
terminates, truncated once 500 steps have elapsed). Computation is in float32; Gymnasium computes
in float64 and casts the observation to float32, so the two agree to float32 precision from the
same state.
"""

import math

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class CartPoleParams:
    """Physical constants and limits; the defaults are Gymnasium's ``CartPole-v1``."""

    gravity: float = 9.8
    """Gravitational acceleration, m/s²."""
    masscart: float = 1.0
    """Mass of the cart, kg."""
    masspole: float = 0.1
    """Mass of the pole, kg."""
    length: float = 0.5
    """Half the pole's length, m (Gymnasium's convention)."""
    force_mag: float = 10.0
    """Magnitude of the force pushing the cart, N."""
    tau: float = 0.02
    """Seconds between state updates."""
    theta_threshold_radians: float = 12 * 2 * math.pi / 360
    """Pole angle beyond which the episode terminates, rad (12°)."""
    x_threshold: float = 2.4
    """Cart position beyond which the episode terminates, m."""
    max_steps: int = 500
    """Steps after which the episode is truncated (``CartPole-v1``'s ``TimeLimit``)."""


@struct.dataclass
class CartPoleState:
    """Cart position and velocity, pole angle and angular velocity, and the step count."""

    x: jax.Array
    x_dot: jax.Array
    theta: jax.Array
    theta_dot: jax.Array
    time: jax.Array


def _observation(state: CartPoleState) -> jax.Array:
    return jnp.stack([state.x, state.x_dot, state.theta, state.theta_dot]).astype(jnp.float32)


class CartPole:
    """Gymnasium's ``CartPole-v1`` with pure, jit- and vmap-able ``reset`` and ``step``.

    Action 0 pushes the cart left, 1 pushes it right. ``step`` does not reset itself.
    """

    def default_params(self) -> CartPoleParams:
        return CartPoleParams()

    def num_actions(self, params: CartPoleParams) -> int:
        return 2

    def observation_shape(self, params: CartPoleParams) -> tuple[int, ...]:
        return (4,)

    def reset(self, key: jax.Array, params: CartPoleParams) -> tuple[jax.Array, CartPoleState]:
        """Draws each of the four state variables uniformly from (-0.05, 0.05)."""
        values = jax.random.uniform(key, (4,), dtype=jnp.float32, minval=-0.05, maxval=0.05)
        state = CartPoleState(
            x=values[0],
            x_dot=values[1],
            theta=values[2],
            theta_dot=values[3],
            time=jnp.int32(0),
        )
        return _observation(state), state

    def step(
        self, key: jax.Array, state: CartPoleState, action: jax.Array, params: CartPoleParams
    ) -> tuple[jax.Array, CartPoleState, jax.Array, jax.Array, jax.Array]:
        """One Euler step of Gymnasium's equations; returns (obs, state, reward, terminated,
        truncated).

        As with ``gymnasium.make("CartPole-v1")``, ``truncated`` is true once ``max_steps`` steps
        have elapsed whether or not the step also terminated; the reward is 1 on every step.
        """
        total_mass = params.masspole + params.masscart
        polemass_length = params.masspole * params.length
        force = jnp.where(action == 1, params.force_mag, -params.force_mag)
        costheta = jnp.cos(state.theta)
        sintheta = jnp.sin(state.theta)

        temp = (force + polemass_length * jnp.square(state.theta_dot) * sintheta) / total_mass
        thetaacc = (params.gravity * sintheta - costheta * temp) / (
            params.length * (4.0 / 3.0 - params.masspole * jnp.square(costheta) / total_mass)
        )
        xacc = temp - polemass_length * thetaacc * costheta / total_mass

        next_state = CartPoleState(
            x=(state.x + params.tau * state.x_dot).astype(jnp.float32),
            x_dot=(state.x_dot + params.tau * xacc).astype(jnp.float32),
            theta=(state.theta + params.tau * state.theta_dot).astype(jnp.float32),
            theta_dot=(state.theta_dot + params.tau * thetaacc).astype(jnp.float32),
            time=(state.time + 1).astype(jnp.int32),
        )
        terminated = (
            (next_state.x < -params.x_threshold)
            | (next_state.x > params.x_threshold)
            | (next_state.theta < -params.theta_threshold_radians)
            | (next_state.theta > params.theta_threshold_radians)
        )
        truncated = next_state.time >= params.max_steps
        reward = jnp.float32(1.0)
        return _observation(next_state), next_state, reward, terminated, truncated
