"""CartPole as pure JAX functions of (state, action, params).

The physics is gymnasium's ``CartPole-v1`` (Barto, Sutton and Anderson 1983; the
equations of Florian 2007), written so that every physical constant is an argument.
Derived quantities (total mass, pole mass times half-length) are computed inside
:func:`transition` from the fields, never stored, so ``params.replace(length=2.0)`` can
never leave a stale cache behind (the bug that gymnasium's cached ``polemass_length``
invites).

Defaults are the paper's setting: a 200-step episode. ``GYMNASIUM_V1`` is gymnasium's
``CartPole-v1`` (500 steps); the two differ in that one field only.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from robust_options.envs._params import param, params_dataclass, static
from robust_options.envs.environment import Environment, uniform_reset
from robust_options.envs.tasks import TaskSpec, TruncatedNormal, linspace


@params_dataclass
class CartPoleParams:
    """Physical and episode parameters of CartPole (gymnasium's names and units)."""

    gravity: float = param(9.8, check="nonnegative", doc="gravitational acceleration [m/s^2]")
    masscart: float = param(1.0, check="positive", doc="mass of the cart [kg]")
    masspole: float = param(0.1, check="positive", doc="mass of the pole [kg]")
    length: float = param(0.5, check="positive", doc="HALF the pole's length [m]")
    force_mag: float = param(10.0, check="nonnegative", doc="force of each push [N]")
    tau: float = param(0.02, check="positive", doc="seconds between state updates [s]")
    theta_threshold_radians: float = param(
        12 * 2 * math.pi / 360, check="positive", doc="pole angle that ends the episode [rad]"
    )
    x_threshold: float = param(2.4, check="positive", doc="cart position that ends the episode [m]")
    max_steps_in_episode: int = param(
        200, check="positive", dtype="int", doc="time limit (truncation) [steps]"
    )
    reset_bound: float = param(
        0.05, check="nonnegative", doc="initial state ~ U(-reset_bound, reset_bound)^4"
    )
    kinematics_integrator: str = static(
        "euler", choices=("euler", "semi-implicit"), doc="gymnasium's integrator option"
    )


GYMNASIUM_V1 = CartPoleParams(max_steps_in_episode=500)

# The paper's CartPole task: the half pole length varies over 0.5-5 m. The paper samples
# its 5 models from "a normal distribution" without a mean or spread; we centre it on the
# range with a standard deviation of a quarter range.
TASK = TaskSpec(
    name="CartPole",
    params_type=CartPoleParams,
    field="length",
    unit="m",
    range=(0.5, 5.0),
    distribution=TruncatedNormal(2.75, 1.125, 0.5, 5.0),
    grid=linspace(0.5, 5.0, 10),
    solved=195.0,
    reward_per_step=1.0,
)


def transition(s: jax.Array, a: jax.Array, params: CartPoleParams) -> jax.Array:
    """One Euler step of the cart-pole dynamics (gymnasium ``CartPoleEnv.step``).

    Args:
      s: ``[x, x_dot, theta, theta_dot]``.
      a: 0 pushes left, 1 pushes right; any other value pushes left, unchecked (use
        :func:`robust_options.envs.checked_mode.checked` to assert the index).
      params: one model (vmap over a batch of params for many models).
    """
    x, x_dot, theta, theta_dot = s[0], s[1], s[2], s[3]
    total_mass = params.masspole + params.masscart
    polemass_length = params.masspole * params.length
    force = jnp.where(a == 1, params.force_mag, -params.force_mag)
    costheta, sintheta = jnp.cos(theta), jnp.sin(theta)
    temp = (force + polemass_length * theta_dot**2 * sintheta) / total_mass
    thetaacc = (params.gravity * sintheta - costheta * temp) / (
        params.length * (4.0 / 3.0 - params.masspole * costheta**2 / total_mass)
    )
    xacc = temp - polemass_length * thetaacc * costheta / total_mass
    if params.kinematics_integrator == "euler":
        x, theta = x + params.tau * x_dot, theta + params.tau * theta_dot
        x_dot, theta_dot = x_dot + params.tau * xacc, theta_dot + params.tau * thetaacc
    else:  # semi-implicit Euler: velocities first, positions from the new velocities
        x_dot, theta_dot = x_dot + params.tau * xacc, theta_dot + params.tau * thetaacc
        x, theta = x + params.tau * x_dot, theta + params.tau * theta_dot
    return jnp.stack([x, x_dot, theta, theta_dot]).astype(s.dtype)


def is_terminal(s: jax.Array, params: CartPoleParams) -> jax.Array:
    """The pole fell past the angle threshold or the cart left the track."""
    return (jnp.abs(s[0]) > params.x_threshold) | (jnp.abs(s[2]) > params.theta_threshold_radians)


def observation(s: jax.Array, params: CartPoleParams) -> jax.Array:
    """CartPole is fully observed: the observation is the state (float32)."""
    del params
    return s.astype(jnp.float32)


def reward(s_next: jax.Array, terminated: jax.Array, params: CartPoleParams) -> jax.Array:
    """+1 for every step, the terminating one included (gymnasium's default)."""
    del s_next, terminated, params
    return jnp.float32(1.0)


class CartPole(Environment[CartPoleParams]):
    """CartPole with explicit params; see the module docstring."""

    name = "CartPole"
    params_type = CartPoleParams
    observation_size = 4
    transition = staticmethod(transition)
    observation = staticmethod(observation)
    is_terminal = staticmethod(is_terminal)
    reward = staticmethod(reward)
    sample_initial = staticmethod(uniform_reset)

    @staticmethod
    def num_actions(params: CartPoleParams | None = None) -> int:
        """Two actions: push left (0), push right (1)."""
        del params
        return 2
