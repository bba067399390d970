"""Acrobot as pure JAX functions of (state, action, params).

The physics is gymnasium's ``Acrobot-v1`` (Sutton and Barto's book; Sutton 1996): one
RK4 step over ``dt`` of the two-link dynamics, then angles wrapped to ``[-pi, pi]`` and
velocities clipped, exactly as gymnasium. As in gymnasium, both links use ``link_moi``
as their moment of inertia, gravity is 9.8, the goal height is measured in units of one
link (``-cos(theta1) - cos(theta1 + theta2) > 1``), and ``link_length_2`` does not enter
the dynamics (only ``link_com_pos_2`` does).

Defaults are the paper's setting: two actions with torques ``[-1, +1]`` and a 500-step
episode. ``GYMNASIUM_V1`` is gymnasium's three-action ``[-1, 0, +1]``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from robust_options.envs._params import param, params_dataclass, static
from robust_options.envs.environment import Environment, uniform_reset
from robust_options.envs.tasks import TaskSpec, TruncatedNormal, linspace

GRAVITY = 9.8


@params_dataclass
class AcrobotParams:
    """Physical and episode parameters of Acrobot (gymnasium's names, lower case)."""

    link_length_1: float = param(1.0, check="positive", doc="length of link 1 [m]")
    link_length_2: float = param(
        1.0, check="positive", doc="length of link 2 [m] (not in the dynamics, as gymnasium)"
    )
    link_mass_1: float = param(1.0, check="positive", doc="mass of link 1 [kg]")
    link_mass_2: float = param(1.0, check="positive", doc="mass of link 2 [kg]")
    link_com_pos_1: float = param(
        0.5, check="positive", doc="position of link 1's centre of mass [m]"
    )
    link_com_pos_2: float = param(
        0.5, check="positive", doc="position of link 2's centre of mass [m]"
    )
    link_moi: float = param(1.0, check="positive", doc="moment of inertia of each link [kg m^2]")
    max_vel_1: float = param(4 * math.pi, check="positive", doc="|dtheta1| clip [rad/s]")
    max_vel_2: float = param(9 * math.pi, check="positive", doc="|dtheta2| clip [rad/s]")
    dt: float = param(0.2, check="positive", doc="integration time step [s]")
    torques: tuple[float, ...] = param(
        (-1.0, 1.0), vector=True, doc="torque of each action on the elbow [N m]"
    )
    max_steps_in_episode: int = param(
        500, check="positive", dtype="int", doc="time limit (truncation) [steps]"
    )
    reset_bound: float = param(
        0.1, check="nonnegative", doc="initial state ~ U(-reset_bound, reset_bound)^4"
    )
    dynamics: str = static(
        "book", choices=("book", "nips"), doc="gymnasium's book_or_nips equations"
    )


GYMNASIUM_V1 = AcrobotParams(torques=(-1.0, 0.0, 1.0))

# The paper's Acrobot task: the mass of link 1 varies over 1-5 kg (sampled as CartPole's,
# centred on the range, a quarter range wide); its evaluation grid reaches 5.5 kg.
TASK = TaskSpec(
    name="Acrobot",
    params_type=AcrobotParams,
    field="link_mass_1",
    unit="kg",
    range=(1.0, 5.0),
    distribution=TruncatedNormal(3.0, 1.0, 1.0, 5.0),
    grid=linspace(1.0, 5.5, 10),
    solved=-100.0,
    reward_per_step=-1.0,
)


def _dsdt(s: jax.Array, torque: jax.Array, params: AcrobotParams) -> jax.Array:
    """Time derivative of ``[theta1, theta2, dtheta1, dtheta2]`` (gymnasium ``_dsdt``)."""
    m1, m2 = params.link_mass_1, params.link_mass_2
    l1, lc1, lc2 = params.link_length_1, params.link_com_pos_1, params.link_com_pos_2
    i1 = i2 = params.link_moi
    theta1, theta2, dtheta1, dtheta2 = s[0], s[1], s[2], s[3]
    d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * jnp.cos(theta2)) + i1 + i2
    d2 = m2 * (lc2**2 + l1 * lc2 * jnp.cos(theta2)) + i2
    phi2 = m2 * lc2 * GRAVITY * jnp.sin(theta1 + theta2)  # = cos(theta1 + theta2 - pi/2)
    phi1 = (
        -m2 * l1 * lc2 * dtheta2**2 * jnp.sin(theta2)
        - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * jnp.sin(theta2)
        + (m1 * lc1 + m2 * l1) * GRAVITY * jnp.sin(theta1)  # = cos(theta1 - pi/2)
        + phi2
    )
    if params.dynamics == "nips":
        ddtheta2 = (torque + d2 / d1 * phi1 - phi2) / (m2 * lc2**2 + i2 - d2**2 / d1)
    else:  # "book": the java implementation and the book
        ddtheta2 = (
            torque + d2 / d1 * phi1 - m2 * l1 * lc2 * dtheta1**2 * jnp.sin(theta2) - phi2
        ) / (m2 * lc2**2 + i2 - d2**2 / d1)
    ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
    return jnp.stack([dtheta1, dtheta2, ddtheta1, ddtheta2])


def floor_mod(y: jax.Array, period: float) -> jax.Array:
    """``jnp.mod(y, period)`` for ``period > 0``, without XLA's remainder op.

    On CPU XLA lowers the remainder to one scalar ``fmodf`` call per element, which does
    not vectorise. Here the truncated remainder is ``y - trunc(y / period) * period``, with
    the quotient lowered by one where the division rounded up to the next integer (it
    never rounds down past one); then, as ``jnp.mod``, a negative remainder is shifted by
    a period. Bit for bit ``jnp.mod``'s while ``|y| < 3 period`` (the product is exact),
    within an ulp beyond.
    """
    rem = y - jnp.trunc(y / period) * period
    rem = jnp.where((rem != 0) & ((rem < 0) != (y < 0)), rem + jnp.sign(y) * period, rem)
    return jnp.where(rem < 0, rem + period, rem)


def _wrap(x: jax.Array, low: float, high: float) -> jax.Array:
    """gymnasium's ``wrap``: shift by whole periods into ``[low, high]``."""
    return jnp.where((x > high) | (x < low), low + floor_mod(x - low, high - low), x)


def transition(s: jax.Array, a: jax.Array, params: AcrobotParams) -> jax.Array:
    """One RK4 step over ``dt`` with torque ``torques[a]``, then wrap and clip.

    Args:
      s: ``[theta1, theta2, dtheta1, dtheta2]``.
      a: integer index into ``params.torques``; unchecked, JAX clamps one past the end
        and counts a negative one from the end
        (use :func:`robust_options.envs.checked_mode.checked` to assert the index).
      params: one model (vmap over a batch of params for many models).
    """
    torque = params.torques[a]
    h = params.dt
    k1 = _dsdt(s, torque, params)
    k2 = _dsdt(s + h / 2 * k1, torque, params)
    k3 = _dsdt(s + h / 2 * k2, torque, params)
    k4 = _dsdt(s + h * k3, torque, params)
    ns = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return jnp.stack(
        [
            _wrap(ns[0], -math.pi, math.pi),
            _wrap(ns[1], -math.pi, math.pi),
            jnp.clip(ns[2], -params.max_vel_1, params.max_vel_1),
            jnp.clip(ns[3], -params.max_vel_2, params.max_vel_2),
        ]
    ).astype(s.dtype)


def is_terminal(s: jax.Array, params: AcrobotParams) -> jax.Array:
    """The tip is above the goal line: ``-cos(theta1) - cos(theta1 + theta2) > 1``."""
    del params
    return -jnp.cos(s[0]) - jnp.cos(s[1] + s[0]) > 1.0


def observation(s: jax.Array, params: AcrobotParams) -> jax.Array:
    """gymnasium's 6-d observation: cos/sin of both angles and both velocities."""
    del params
    return jnp.stack(
        [jnp.cos(s[0]), jnp.sin(s[0]), jnp.cos(s[1]), jnp.sin(s[1]), s[2], s[3]]
    ).astype(jnp.float32)


def reward(s_next: jax.Array, terminated: jax.Array, params: AcrobotParams) -> jax.Array:
    """-1 per step, 0 on the step that reaches the goal."""
    del s_next, params
    return jnp.where(terminated, 0.0, -1.0).astype(jnp.float32)


class Acrobot(Environment[AcrobotParams]):
    """Acrobot swing-up with explicit params; see the module docstring."""

    name = "Acrobot"
    params_type = AcrobotParams
    observation_size = 6
    transition = staticmethod(transition)
    observation = staticmethod(observation)
    is_terminal = staticmethod(is_terminal)
    reward = staticmethod(reward)
    sample_initial = staticmethod(uniform_reset)

    @staticmethod
    def num_actions(params: AcrobotParams | None = None) -> int:
        """One action per entry of ``params.torques`` (default: the paper's two)."""
        params = AcrobotParams() if params is None else params
        return params.torques.shape[-1]
