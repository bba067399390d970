"""The traced hyperparameters of a deep run: the config fields that reach it as arrays.

rejax's traced/static split: the fields declared ``traced=True`` in
:class:`~robust_options.deep.config.DQNConfig` reach the compiled run as float32 arrays in
a :class:`Hyperparams`, carried in the runner state, so ``jax.vmap(agent.train)(keys,
hyperparams)`` runs many configs x seeds in one compiled call, and a checkpoint holds its
own hyperparameters. The fields are written out (an IDE sees them); a test checks that
they are exactly the config's traced fields, in order.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Hyperparams:
    """The traced hyperparameters of one run, float32 arrays (see ``DQNConfig`` for each
    field's meaning); integer fields are floats here (exact below 2**24).

    Built by :func:`hyperparams_of`; stack several (:func:`stack_hyperparams`) to ``vmap``
    training over configs.
    """

    learning_rate: jax.Array
    adam_eps: jax.Array
    max_grad_norm: jax.Array
    gamma: jax.Array
    huber_delta: jax.Array
    target_tau: jax.Array
    cvar_alpha: jax.Array
    contamination: jax.Array
    worst_model_rate: jax.Array
    acting_model: jax.Array
    epsilon_start: jax.Array
    epsilon_end: jax.Array
    exploration_steps: jax.Array


def hyperparams_of(config: Any) -> Hyperparams:
    """The traced fields of ``config`` as float32 scalars."""
    names = Hyperparams.__dataclass_fields__
    return Hyperparams(**{name: jnp.asarray(getattr(config, name), jnp.float32) for name in names})


def stack_hyperparams(configs: Sequence[Any]) -> Hyperparams:
    """The hyperparameters of ``configs`` stacked on a leading axis (for ``vmap``)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *(hyperparams_of(c) for c in configs))
