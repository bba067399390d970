"""The functional environment API shared by every robust-options environment.

gymnax-style: the environment object holds no state and no parameters. Every method is
a pure function of explicit arguments, so each one jits and vmaps over keys, states,
actions *and params*: a worst case over an uncertainty set is a ``vmap`` over params, the
idea README.md opens with. An environment is defined by five pure pieces of physics, given
by each subclass:

* ``transition(s, a, params) -> s'``: deterministic dynamics of the physical state;
* ``observation(s, params) -> obs``;
* ``is_terminal(s, params) -> bool``;
* ``reward(s_next, terminated, params) -> float``;
* ``sample_initial(key, params) -> s``: the reset distribution.

From these the base class builds ``reset`` and ``step``; ``step`` auto-resets by
*resampling* the initial state and reports ``terminated`` and ``truncated`` separately.
"""

from __future__ import annotations

import abc
from typing import Any, Generic, TypeVar

import jax
import jax.numpy as jnp
from flax import struct

ParamsT = TypeVar("ParamsT")


@struct.dataclass
class EnvState:
    """State of one environment: the physical state vector and the episode clock."""

    physics: jax.Array  # the physical state ``s`` that ``transition`` maps to ``s'``
    time: jax.Array  # steps taken in the current episode (int32)


_THREEFRY_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def threefry_2x32_block(
    key_data: jax.Array, x0: jax.Array, x1: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """One block of the Threefry-2x32 PRF (20 rounds; Salmon et al. 2011), unrolled.

    Bit-identical to ``jax.extend.random.threefry_2x32`` on the same key and counter
    (tested), but written as plain uint32 arithmetic: on CPU, JAX lowers its own
    threefry to a rolled loop that XLA cannot fuse into the surrounding step, while this
    fuses, so the auto-resetting step gets a little faster and never slower
    (BENCHMARKS.md measures it).
    """
    k0, k1 = key_data[0], key_data[1]
    ks = (k0, k1, k0 ^ k1 ^ jnp.uint32(0x1BD11BDA))
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for i in range(5):
        for r in _THREEFRY_ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = ((x1 << jnp.uint32(r)) | (x1 >> jnp.uint32(32 - r))) ^ x0
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + jnp.uint32(i + 1)
    return x0, x1


def random_64_bits(key: jax.Array) -> jax.Array:
    """Two uniformly random uint32 words from ``key``.

    For threefry keys, one block of the threefry-2x32 PRF on ``key``'s data with counter
    ``(0, 1)`` yields both words, as ``jax.random.bits`` does without
    ``jax_threefry_partitionable``; the partitionable default would spend two blocks on
    them. Other key types fall back to ``jax.random.bits``.
    """
    if str(jax.random.key_impl(key)) == "threefry2x32":
        data = jax.random.key_data(key)
        return jnp.stack(threefry_2x32_block(data, jnp.uint32(0), jnp.uint32(1)))
    return jax.random.bits(key, (2,), jnp.uint32)


def uniform_reset(key: jax.Array, params: Any) -> jax.Array:
    """Each of the four state variables uniform in ``[-reset_bound, reset_bound)``.

    The reset distribution of gymnasium's CartPole (bound 0.05) and Acrobot (0.1), on a
    grid of 2^16 evenly spaced values per variable (spacing ``reset_bound / 2^15``, about
    1.5e-6 for CartPole). ``step`` draws a reset state at every step (its auto-reset is a
    select, as everything under ``vmap``), so this draw is a large part of its cost: 64
    random bits from one threefry block instead of four float32 draws (four blocks)
    make the step faster, the more so the larger the batch (BENCHMARKS.md measures it),
    and no RL experiment can tell the grid from a continuum.
    """
    bits = random_64_bits(key)
    halves = jnp.concatenate([bits >> 16, bits & 0xFFFF])  # four independent 16-bit draws
    unit = halves.astype(jnp.result_type(float)) * (2.0 / 65536.0) - 1.0  # in [-1, 1)
    return unit * params.reset_bound


class Environment(abc.ABC, Generic[ParamsT]):
    """A parameterised environment with a gymnax-style functional API.

    Class attributes:
      name: the registry name (``envs.make(name)``).
      params_type: the params dataclass; ``default_params`` is ``params_type()``.
      continuous: whether actions are real vectors of length ``action_size`` (``False``,
        the default: an action is an index in ``range(num_actions(params))``). A continuous
        environment's ``num_actions`` raises ``ValueError``.
      action_size: for a continuous environment, the length of the action vector.
      action_high: for a continuous environment, the symmetric bound of the action space
        (gymnasium's ``Box`` high): a policy's action lies in ``[-action_high,
        action_high]``. ``transition`` itself may clip further (Pendulum clips to
        ``params.max_torque``).
    """

    name: str
    params_type: type
    continuous: bool = False
    action_size: int = 1
    action_high: float = 1.0

    # ---- physics, supplied by each environment -------------------------------------
    @staticmethod
    @abc.abstractmethod
    def transition(s: jax.Array, a: jax.Array, params: ParamsT) -> jax.Array:
        """One deterministic step of the physical state."""

    @staticmethod
    @abc.abstractmethod
    def observation(s: jax.Array, params: ParamsT) -> jax.Array:
        """What the agent sees of physical state ``s``."""

    @staticmethod
    @abc.abstractmethod
    def is_terminal(s: jax.Array, params: ParamsT) -> jax.Array:
        """Whether ``s`` ends the episode (a true termination, not a time limit)."""

    @staticmethod
    @abc.abstractmethod
    def reward(s_next: jax.Array, terminated: jax.Array, params: ParamsT) -> jax.Array:
        """Reward of the step that reached ``s_next``."""

    @staticmethod
    @abc.abstractmethod
    def sample_initial(key: jax.Array, params: ParamsT) -> jax.Array:
        """A draw from the reset distribution of the physical state."""

    @staticmethod
    @abc.abstractmethod
    def num_actions(params: ParamsT) -> int:
        """Number of discrete actions (a static shape, read from ``params``); a
        continuous environment raises ``ValueError`` (see ``action_size``)."""

    @property
    @abc.abstractmethod
    def observation_size(self) -> int:
        """Length of the observation vector."""

    # ---- the API --------------------------------------------------------------------
    @property
    def default_params(self) -> ParamsT:
        """The nominal model (the paper's settings)."""
        return self.params_type()

    def reset(self, key: jax.Array, params: ParamsT | None = None) -> tuple[jax.Array, EnvState]:
        """Starts an episode: ``(obs, state)`` with ``s`` drawn from the reset distribution."""
        params = self.default_params if params is None else params
        s = self.sample_initial(key, params)
        return self.observation(s, params), EnvState(physics=s, time=jnp.zeros((), jnp.int32))

    def step_env(
        self, state: EnvState, action: jax.Array, params: ParamsT | None = None
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array]:
        """One step without auto-reset: ``(obs, state, reward, terminated, truncated)``.

        ``truncated`` is true when the step reaches ``params.max_steps_in_episode``, as
        gymnasium's ``TimeLimit`` reports it (whether or not the step also terminated).
        """
        params = self.default_params if params is None else params
        s_next = self.transition(state.physics, action, params)
        time = state.time + 1
        terminated = self.is_terminal(s_next, params)
        truncated = time >= params.max_steps_in_episode
        reward = self.reward(s_next, terminated, params)
        next_state = EnvState(physics=s_next, time=time)
        return self.observation(s_next, params), next_state, reward, terminated, truncated

    def step(
        self,
        key: jax.Array,
        state: EnvState,
        action: jax.Array,
        params: ParamsT | None = None,
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
        """One step with auto-reset: ``(obs, state, reward, done, info)``.

        When the episode ends, the returned ``obs`` and ``state`` are those of a freshly
        *sampled* initial state (``key`` drives the draw). ``info`` holds
        ``terminated`` and ``truncated`` (bootstrap through the second, never the
        first), and ``final_observation`` / ``final_state``, the step's real outcome.
        """
        params = self.default_params if params is None else params
        obs, next_state, reward, terminated, truncated = self.step_env(state, action, params)
        done = terminated | truncated
        reset_obs, reset_state = self.reset(key, params)
        new_state = jax.tree.map(lambda r, n: jnp.where(done, r, n), reset_state, next_state)
        new_obs = jnp.where(done, reset_obs, obs)
        info = {
            "terminated": terminated,
            "truncated": truncated,
            "final_observation": obs,
            "final_state": next_state,
        }
        return new_obs, new_state, reward, done, info

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"
