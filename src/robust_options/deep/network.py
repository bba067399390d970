"""The Q-network of the paper's deep experiments: a shared trunk and one head per option.

Section "Non-linear ROPI: RO-DQN": 3 fully-connected hidden layers of 128 ReLU units.
The single-head *DQN* (the misspecified agent) maps every task's observation through the
same three layers and one output layer. *Option-DQN* duplicates the last hidden layer
and the output layer, one copy ("option head") per task; the first two hidden layers
stay shared. A head is chosen by a static Python ``int``, so a forward pass computes only
the head it uses and the other heads' parameters get exactly zero gradient. Either network
may end each head in a dueling output layer (``dueling``: a value and advantages).

Input layout: one observation vector of ``input_size = max`` over the tasks (6: Acrobot's
``[cos th1, sin th1, cos th2, sin th2, dth1, dth2]``); a shorter observation (CartPole's
``[x, x_dot, theta, theta_dot]``) fills the first entries and the rest are zeros
(:func:`pad_observation`). Both tasks thus share the same input units, and there is no
task flag: the single-head DQN is told nothing about which task it is acting in. (The
tasks' observation *distributions* still differ, e.g. Acrobot's cosines sit near 1
where CartPole's position and angle sit near 0, so a network can infer the task from
the data; it is not handed it.)
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp


def pad_observation(obs: jax.Array, size: int) -> jax.Array:
    """``obs`` (last axis ``d <= size``) followed by ``size - d`` zeros: the shared layout."""
    pad = size - obs.shape[-1]
    if pad < 0:
        raise ValueError(f"observation of size {obs.shape[-1]} exceeds the input size {size}")
    return jnp.pad(obs, [(0, 0)] * (obs.ndim - 1) + [(0, pad)])


def dueling_q(value: jax.Array, advantage: jax.Array) -> jax.Array:
    """``Q = V + A - mean_a A`` (Wang et al. 2016, eq. 9).

    ``value`` is ``(..., 1)``, ``advantage`` ``(..., num_actions)``. Subtracting the mean
    advantage makes ``V`` and ``A`` identifiable without changing the greedy action.
    """
    return value + advantage - jnp.mean(advantage, axis=-1, keepdims=True)


class Head(nn.Module):
    """An option head: the last hidden layer (ReLU) and the linear output layer.

    With ``dueling`` the output layer is a state value and one advantage per action,
    combined by :func:`dueling_q`; without it, one linear layer ``q``.
    """

    hidden_size: int
    num_actions: int
    dueling: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = nn.relu(nn.Dense(self.hidden_size, name="hidden")(x))
        if not self.dueling:
            return nn.Dense(self.num_actions, name="q")(x)
        value = nn.Dense(1, name="value")(x)
        return dueling_q(value, nn.Dense(self.num_actions, name="advantage")(x))


class QNetwork(nn.Module):
    """Q-values ``(..., num_actions)`` of padded observations ``(..., input_size)``.

    Attributes:
      num_actions: outputs of each head.
      num_heads: 1 for the single-head DQN, one per task for Option-DQN.
      hidden_size: width of the three hidden layers (the paper: 128).
      dueling: every head outputs a value and advantages (:func:`dueling_q`).
    """

    num_actions: int
    num_heads: int = 1
    hidden_size: int = 128
    dueling: bool = False

    def setup(self) -> None:
        self.trunk = [nn.Dense(self.hidden_size) for _ in range(2)]
        self.heads = [
            Head(self.hidden_size, self.num_actions, self.dueling) for _ in range(self.num_heads)
        ]

    def features(self, obs: jax.Array) -> jax.Array:
        """The shared trunk: the first two hidden layers."""
        for layer in self.trunk:
            obs = nn.relu(layer(obs))
        return obs

    def __call__(self, obs: jax.Array, head: int) -> jax.Array:
        """Q-values from head ``head`` (a static ``int``)."""
        return self.heads[head](self.features(obs))

    def all_heads(self, obs: jax.Array) -> jax.Array:
        """Q-values of every head, ``(num_heads, ..., num_actions)``; used to initialise."""
        x = self.features(obs)
        return jnp.stack([head(x) for head in self.heads])
