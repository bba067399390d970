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

import itertools
from collections.abc import Sequence
from typing import Any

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


def _split(x: jax.Array, sizes: Sequence[int]) -> list[jax.Array]:
    """``x`` cut along its first axis into consecutive pieces of ``sizes`` rows."""
    return jnp.split(x, list(itertools.accumulate(sizes))[:-1]) if len(sizes) > 1 else [x]


class StackedDense(nn.Module):
    """``num`` independent dense layers with their parameters stacked on a leading axis.

    ``layer(x, index)`` applies layer ``index`` (a static ``int``) to ``x`` (``(..., in)``);
    ``layer(x)`` applies layer ``i`` to ``x[i]`` (``x`` is ``(num, ..., in)``) as one
    batched matrix product, cheaper on CPU than ``num`` small ones.
    """

    num: int
    features: int

    @nn.compact
    def __call__(self, x: jax.Array, index: int | None = None) -> jax.Array:
        shape = (self.num, x.shape[-1], self.features)
        kernel = self.param("kernel", nn.initializers.lecun_normal(batch_axis=(0,)), shape)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.num, self.features))
        if index is not None:
            return x @ kernel[index] + bias[index]
        out = jnp.einsum("h...i,hio->h...o", x, kernel)
        return out + bias.reshape(self.num, *(1,) * (x.ndim - 2), self.features)


class OptionHeads(nn.Module):
    """The option heads: each the last hidden layer (ReLU) and the linear output layer.

    With ``dueling`` the output layer is a state value and one advantage per action,
    combined by :func:`dueling_q`. ``heads(x, head)`` is head ``head``'s Q-values;
    ``heads(x)`` those of head ``i`` for ``x[i]``.
    """

    num_heads: int
    hidden_size: int
    num_actions: int
    dueling: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, head: int | None = None) -> jax.Array:
        dense = lambda features, name: StackedDense(self.num_heads, features, name=name)
        x = nn.relu(dense(self.hidden_size, "hidden")(x, head))
        if not self.dueling:
            return dense(self.num_actions, "q")(x, head)
        value = dense(1, "value")(x, head)
        return dueling_q(value, dense(self.num_actions, "advantage")(x, head))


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
        self.heads = OptionHeads(self.num_heads, self.hidden_size, self.num_actions, self.dueling)

    def features(self, obs: jax.Array) -> jax.Array:
        """The shared trunk: the first two hidden layers."""
        for layer in self.trunk:
            obs = nn.relu(layer(obs))
        return obs

    def __call__(self, obs: jax.Array, head: int) -> jax.Array:
        """Q-values from head ``head`` (a static ``int``)."""
        return self.heads(self.features(obs), head)

    def grouped(self, obs: Sequence[jax.Array], heads: Sequence[int]) -> list[jax.Array]:
        """Q-values of each group of observations from its head, with one trunk pass.

        ``obs[i]`` (leading axes any shape) goes through head ``heads[i]`` (static ints).
        The groups' rows are concatenated so that the shared layers run once on all of
        them; groups of equal size, one per head in head order, share one batched head
        pass, and groups that share a head share its pass.
        """
        flat = [o.reshape(-1, o.shape[-1]) for o in obs]
        sizes = [f.shape[0] for f in flat]
        x = self.features(jnp.concatenate(flat) if len(flat) > 1 else flat[0])
        if len(set(heads)) == 1:
            parts = _split(self.heads(x, heads[0]), sizes)
        elif list(heads) == list(range(self.num_heads)) and len(set(sizes)) == 1:
            q = self.heads(x.reshape(self.num_heads, sizes[0], -1))
            parts = list(q)
        else:
            parts = [self.heads(xi, h) for h, xi in zip(heads, _split(x, sizes), strict=True)]
        return [q.reshape(*o.shape[:-1], -1) for q, o in zip(parts, obs, strict=True)]

    def all_heads(self, obs: jax.Array) -> jax.Array:
        """Q-values of every head, ``(num_heads, ..., num_actions)``; used to initialise."""
        x = self.features(obs)
        return self.heads(jnp.broadcast_to(x, (self.num_heads, *x.shape)))


def keep_heads(new: Any, old: Any, kept: jax.Array) -> Any:
    """``new`` with the option heads where ``kept`` (one bool per head) taken from ``old``.

    Works on params and on any tree that mirrors them (Adam's moments): every leaf under a
    ``"heads"`` key has the head axis first.
    """

    def pick(path: tuple, n: jax.Array, o: jax.Array) -> jax.Array:
        if not any(getattr(k, "key", None) == "heads" for k in path):
            return n
        return jnp.where(kept.reshape(kept.shape + (1,) * (n.ndim - 1)), o, n)

    return jax.tree_util.tree_map_with_path(pick, new, old)
