"""Pendulum (inverted-pendulum swing-up) as pure JAX functions of (state, action, params).

The physics is gymnasium's ``Pendulum-v1``: a torque ``u = clip(a[0], -max_torque,
max_torque)`` on a rod of mass ``m`` and length ``l``, one semi-implicit Euler step over
``dt`` (velocity first, clipped to ``max_speed``, then the angle from the new velocity).
The angle is not wrapped (as gymnasium's state); ``theta = 0`` is upright. The action is
continuous: a vector of ``action_size = 1`` real torque in ``[-action_high, action_high] =
[-2, 2]`` (gymnasium's action space), which ``transition`` clips to ``params.max_torque``.

**The cost lives in the state.** gymnasium's reward is ``-(angle_normalize(th)^2 + 0.1
thdot^2 + 0.001 u^2)`` of the *pre-step* state and the clipped torque, while our
``reward(s_next, terminated, params)`` sees only the state reached. So the physical state
is ``s = [theta, theta_dot, cost]``: :func:`transition` stores the cost of the step it
took in ``s_next[2]`` and :func:`reward` is ``-s_next[2]``. The third entry is bookkeeping,
not physics: ``transition`` and :func:`observation` never read it, so every (s, a, params)
backup (``s'_p = transition(s, a, p)``, ``r_p = reward(s'_p)``) gets gymnasium's reward of
that step under model ``p``. A reset state has cost 0.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from robust_options.envs._params import param, params_dataclass
from robust_options.envs.acrobot import floor_mod
from robust_options.envs.environment import Environment, random_64_bits
from robust_options.envs.tasks import TaskSpec, TruncatedNormal, linspace


@params_dataclass
class PendulumParams:
    """Physical and episode parameters of Pendulum (gymnasium's names and units)."""

    max_speed: float = param(8.0, check="positive", doc="|theta_dot| clip [rad/s]")
    max_torque: float = param(2.0, check="positive", doc="|torque| clip [N m]")
    dt: float = param(0.05, check="positive", doc="integration time step [s]")
    g: float = param(10.0, check="nonnegative", doc="gravitational acceleration [m/s^2]")
    m: float = param(1.0, check="positive", doc="mass of the rod [kg]")
    l: float = param(1.0, check="positive", doc="length of the rod [m]")  # noqa: E741
    max_steps_in_episode: int = param(
        200, check="positive", dtype="int", doc="time limit (truncation) [steps]"
    )


# The task: the rod's mass varies over 0.5-2 kg, sampled as CartPole's (a normal centred on
# the range, a quarter range wide); its default box is mass x length. The most negative
# reward of a step at the nominal model is minus pi^2 + 0.1 max_speed^2 + 0.001 max_torque^2.
TASK = TaskSpec(
    name="Pendulum",
    params_type=PendulumParams,
    field="m",
    unit="kg",
    range=(0.5, 2.0),
    distribution=TruncatedNormal(1.25, 0.375, 0.5, 2.0),
    grid=linspace(0.5, 2.0, 7),
    solved=-200.0,
    reward_per_step=-(math.pi**2 + 0.1 * 8.0**2 + 0.001 * 2.0**2),
    box=(("m", 0.5, 2.0), ("l", 0.5, 1.5)),
)


def angle_normalize(x: jax.Array) -> jax.Array:
    """gymnasium's ``angle_normalize``: ``((x + pi) mod 2 pi) - pi``, in ``[-pi, pi)``."""
    return floor_mod(x + math.pi, 2 * math.pi) - math.pi


def transition(s: jax.Array, a: jax.Array, params: PendulumParams) -> jax.Array:
    """One step of the pendulum (gymnasium ``PendulumEnv.step``), the step's cost stored.

    Args:
      s: ``[theta, theta_dot, cost]``; ``cost`` (the previous step's) is not read.
      a: the torque, a vector of length 1 (a scalar is accepted too), clipped to
        ``[-max_torque, max_torque]``.
      params: one model (vmap over a batch of params for many models).

    Returns:
      ``[theta', theta_dot', cost]`` with ``cost = angle_normalize(theta)^2 + 0.1
      theta_dot^2 + 0.001 u^2`` of the pre-step state and the clipped torque ``u``.
    """
    th, thdot = s[0], s[1]
    a = jnp.asarray(a)
    u = jnp.clip(a if a.ndim == 0 else a[0], -params.max_torque, params.max_torque)
    g, m, l, dt = params.g, params.m, params.l, params.dt  # noqa: E741
    cost = angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2
    newthdot = thdot + (3 * g / (2 * l) * jnp.sin(th) + 3.0 / (m * l**2) * u) * dt
    newthdot = jnp.clip(newthdot, -params.max_speed, params.max_speed)
    newth = th + newthdot * dt
    return jnp.stack([newth, newthdot, cost]).astype(s.dtype)


def observation(s: jax.Array, params: PendulumParams) -> jax.Array:
    """gymnasium's observation ``[cos theta, sin theta, theta_dot]`` (float32)."""
    del params
    return jnp.stack([jnp.cos(s[0]), jnp.sin(s[0]), s[1]]).astype(jnp.float32)


def is_terminal(s: jax.Array, params: PendulumParams) -> jax.Array:
    """Never: Pendulum only ends at its time limit (gymnasium's ``terminated`` is always
    ``False``). There is no non-finite guard: with valid params the state stays finite
    (the velocity is clipped), and ending an episode on a ``nan`` would hide the bug behind
    an auto-reset; checked mode (``envs.checked``) reports non-finite observations."""
    del s, params
    return jnp.zeros((), bool)


def reward(s_next: jax.Array, terminated: jax.Array, params: PendulumParams) -> jax.Array:
    """Minus the cost of the step that reached ``s_next`` (stored there by
    :func:`transition`): gymnasium's reward, of the pre-step state and clipped torque."""
    del terminated, params
    return (-s_next[2]).astype(jnp.float32)


def sample_initial(key: jax.Array, params: PendulumParams) -> jax.Array:
    """gymnasium's reset: ``theta ~ U[-pi, pi)``, ``theta_dot ~ U[-1, 1)``; cost 0.

    Both draws from the 64 random bits of one threefry block (as
    :func:`robust_options.envs.environment.uniform_reset`), 24 bits each.
    """
    del params
    bits = random_64_bits(key)
    unit = (bits >> 8).astype(jnp.result_type(float)) * (2.0 / 16777216.0) - 1.0  # [-1, 1)
    return jnp.stack([math.pi * unit[0], unit[1], jnp.zeros_like(unit[0])])


class Pendulum(Environment[PendulumParams]):
    """Pendulum swing-up with explicit params and a continuous action; see the module
    docstring."""

    name = "Pendulum"
    params_type = PendulumParams
    continuous = True
    action_size = 1
    action_high = 2.0  # gymnasium's action space; transition clips to params.max_torque
    observation_size = 3
    transition = staticmethod(transition)
    observation = staticmethod(observation)
    is_terminal = staticmethod(is_terminal)
    reward = staticmethod(reward)
    sample_initial = staticmethod(sample_initial)

    @staticmethod
    def num_actions(params: PendulumParams | None = None) -> int:
        """Refused: Pendulum's actions are continuous."""
        del params
        raise ValueError(
            "Pendulum's actions are continuous (a torque vector of action_size="
            f"{Pendulum.action_size} reals in [-action_high, action_high] = "
            f"[-{Pendulum.action_high}, {Pendulum.action_high}]), so it has no num_actions"
        )
