"""The actor-critic network: option heads over a shared trunk, and the action distributions.

Laid out as Option-DQN's Q-network (:mod:`robust_options.qlearning.network`): the first two
hidden layers are shared by every task and each task has its own head, the third hidden
layer and the output layer. The actor and the critic are two such networks (PPO's usual
split, as PureJaxRL and rejax write it: a shared actor-critic trunk lets the value loss's
scale shape the policy's features). A head is chosen by a static ``int``, so the other
heads get exactly zero gradient. Observations are padded to one input size
(:func:`~robust_options.qlearning.network.pad_observation`).

A discrete head outputs logits; a continuous one the mean of a diagonal Gaussian with a
state-independent log standard deviation per head. The environment is handed the sample
clipped to its action bound (a clipped Gaussian); log-probabilities are those of the
unclipped sample (CleanRL, PureJaxRL).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

LOG_2PI = math.log(2 * math.pi)


def scaled_init(scale: float) -> nn.initializers.Initializer:
    """Weights of variance ``scale^2 / fan_in``: PPO's usual gains (sqrt 2 for hidden
    layers, 0.01 for the policy output, 1 for the value), on a truncated normal rather
    than PureJaxRL's orthogonal matrices, whose QR (a LAPACK call) deadlocks jax 0.10's
    CPU client when the seeds' groups initialise on several devices at once."""
    return nn.initializers.variance_scaling(scale**2, "fan_in", "truncated_normal")


@dataclasses.dataclass(frozen=True)
class ActionSpec:
    """A task's actions: ``size`` logits (discrete) or a ``size``-vector in ``[-high, high]``."""

    continuous: bool
    size: int
    high: float = 1.0


def action_spec(env) -> ActionSpec:
    """The :class:`ActionSpec` of an environment (``continuous``, ``action_size``,
    ``action_high``; else ``num_actions``)."""
    if getattr(env, "continuous", False):
        return ActionSpec(True, int(env.action_size), float(env.action_high))
    return ActionSpec(False, int(env.num_actions(env.default_params)))


class Head(nn.Module):
    """A task's head: ``layers`` hidden layers of its own (the paper's option head: one, the
    third hidden layer) and a linear output layer."""

    hidden_size: int
    features: int
    output_scale: float  # the output layer's init gain (:func:`scaled_init`)
    activation: str
    layers: int = 1

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for _ in range(self.layers):
            hidden = nn.Dense(self.hidden_size, kernel_init=scaled_init(np.sqrt(2)))
            x = getattr(nn, self.activation)(hidden(x))
        return nn.Dense(self.features, kernel_init=scaled_init(self.output_scale))(x)


class Trunk(nn.Module):
    """The shared hidden layers."""

    hidden_size: int
    activation: str

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = getattr(nn, self.activation)
        for _ in range(2):
            x = act(nn.Dense(self.hidden_size, kernel_init=scaled_init(np.sqrt(2)))(x))
        return x


class ActorCritic(nn.Module):
    """``(policy output, value)`` of padded observations through task ``task``'s heads.

    The policy output is logits ``(..., n)`` for a discrete task, the Gaussian's mean
    ``(..., size)`` for a continuous one (its log standard deviation is :meth:`log_std`).
    """

    actions: Sequence[ActionSpec]
    hidden_size: int = 64
    activation: str = "tanh"
    head_layers: int = 1

    def setup(self) -> None:
        self.actor_trunk = Trunk(self.hidden_size, self.activation)
        self.critic_trunk = Trunk(self.hidden_size, self.activation)
        h, act, n = self.hidden_size, self.activation, self.head_layers
        self.policy_heads = [Head(h, a.size, 0.01, act, n) for a in self.actions]
        self.value_heads = [Head(h, 1, 1.0, act, n) for _ in self.actions]
        self.log_stds = [
            self.param(f"log_std_{k}", nn.initializers.zeros_init(), (a.size,))
            for k, a in enumerate(self.actions)
        ]

    def policy(self, obs: jax.Array, task: int) -> jax.Array:
        return self.policy_heads[task](self.actor_trunk(obs))

    def value(self, obs: jax.Array, task: int) -> jax.Array:
        return self.value_heads[task](self.critic_trunk(obs))[..., 0]

    def log_std(self, task: int) -> jax.Array:
        return self.log_stds[task]

    def __call__(self, obs: jax.Array, task: int) -> tuple[jax.Array, jax.Array]:
        return self.policy(obs, task), self.value(obs, task)

    def all_heads(self, obs: jax.Array) -> list[jax.Array]:
        """Every head's outputs; used to initialise all parameters."""
        return [(self(obs, k), self.log_std(k)) for k in range(len(self.actions))]


# ---- the action distributions: categorical over logits, diagonal Gaussian ---------------
def sample(key: jax.Array, out: jax.Array, log_std: jax.Array, spec: ActionSpec) -> jax.Array:
    """A draw of the policy: an index, or the unclipped Gaussian sample."""
    if not spec.continuous:
        return jax.random.categorical(key, out).astype(jnp.int32)
    return out + jnp.exp(log_std) * jax.random.normal(key, out.shape)


def log_prob(out: jax.Array, log_std: jax.Array, action: jax.Array, spec: ActionSpec) -> jax.Array:
    """``log pi(a | s)``: the categorical's, or the Gaussian density's summed over dims."""
    if not spec.continuous:
        logp = jax.nn.log_softmax(out)
        return jnp.take_along_axis(logp, action[..., None].astype(jnp.int32), axis=-1)[..., 0]
    z = (action - out) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * LOG_2PI, axis=-1)


def entropy(out: jax.Array, log_std: jax.Array, spec: ActionSpec) -> jax.Array:
    """The policy's entropy at each state (nats)."""
    if not spec.continuous:
        logp = jax.nn.log_softmax(out)
        return -jnp.sum(jnp.exp(logp) * logp, axis=-1)
    per_dim = 0.5 + 0.5 * LOG_2PI + log_std
    return jnp.broadcast_to(jnp.sum(per_dim), out.shape[:-1])


def mode(out: jax.Array, spec: ActionSpec) -> jax.Array:
    """The greedy action: the most likely index, or the mean clipped to the bound."""
    if not spec.continuous:
        return jnp.argmax(out, axis=-1).astype(jnp.int32)
    return env_action(out, spec)


def env_action(action: jax.Array, spec: ActionSpec) -> jax.Array:
    """What the environment is handed: the index, or the sample clipped to ``[-high, high]``."""
    if not spec.continuous:
        return action
    return jnp.clip(action, -spec.high, spec.high)
