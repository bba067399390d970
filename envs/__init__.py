"""Pure-JAX, parameterised environments (``robust_options.envs``).

>>> import jax
>>> from robust_options import envs
>>> env = envs.make("CartPole")
>>> params = env.default_params.replace(length=2.0)  # half-pole length, metres
>>> obs, state = env.reset(jax.random.key(0), params)
>>> obs, state, reward, done, info = env.step(jax.random.key(1), state, 1, params)

The adapters are imported on first use, so importing this package imports neither
gymnasium nor brax: ``envs.gymnasium_adapter`` and ``envs.brax_adapter`` (attributes or
imports) load them; importing the gymnasium adapter registers the gymnasium ids
(``robust_options/CartPole-v0``, ...; :mod:`robust_options.envs.gymnasium_adapter`).

The task names resolve in :mod:`.registry` (``make``, ``register``, ``REGISTRY``,
``TASKS``, re-exported here); the uncertainty sets are :mod:`.sets` (finite),
:mod:`.boxes` (continuous) and :mod:`.specs` (the one text grammar that names either).
A task of one's own declares its params with ``params_dataclass`` and ``param`` (or
``static``), re-exported here from :mod:`._params`, and describes itself in a
:class:`TaskSpec`.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

import numpy as np

from robust_options.envs import _params, acrobot, boxes, cartpole, pendulum, registry, sets, specs
from robust_options.envs._params import (
    field_docs,
    from_dict,
    param,
    params_dataclass,
    static,
    to_dict,
)
from robust_options.envs.acrobot import Acrobot, AcrobotParams
from robust_options.envs.cartpole import CartPole, CartPoleParams
from robust_options.envs.checked_mode import CheckedEnvironment, checked
from robust_options.envs.environment import Environment, EnvState
from robust_options.envs.pendulum import Pendulum, PendulumParams
from robust_options.envs.registry import REGISTRY, TASKS, make, register
from robust_options.envs.tasks import GRID_DECIMALS, TaskSpec


def check_single_model(params: Any) -> None:
    """Raises ``ValueError`` if ``params`` holds a batch of models rather than one.

    An adapter simulates one model; a batch (e.g. ``length=[1.0, 2.0]``) would silently
    broadcast the state into a batch instead, so it is refused with the field's name.
    """
    nominal = type(params)()
    for name in _params.traced_fields(params):
        ndim, expected = np.ndim(getattr(params, name)), np.ndim(getattr(nominal, name))
        if ndim != expected:
            raise ValueError(
                f"{type(params).__name__}.{name} must hold one model's value "
                f"({expected}-d), got shape {np.shape(getattr(params, name))}; "
                "batches of models belong to the functional API (vmap over params)"
            )


_ADAPTERS = ("gymnasium_adapter", "brax_adapter")  # the modules that import gymnasium / brax


def __getattr__(name: str) -> ModuleType:
    """``envs.gymnasium_adapter`` and ``envs.brax_adapter``, imported on first access."""
    if name in _ADAPTERS:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "GRID_DECIMALS",
    "REGISTRY",
    "TASKS",
    "Acrobot",
    "AcrobotParams",
    "CartPole",
    "CartPoleParams",
    "CheckedEnvironment",
    "EnvState",
    "Environment",
    "Pendulum",
    "PendulumParams",
    "TaskSpec",
    "acrobot",
    "boxes",
    "cartpole",
    "check_single_model",
    "checked",
    "field_docs",
    "from_dict",
    "make",
    "param",
    "params_dataclass",
    "pendulum",
    "register",
    "registry",
    "sets",
    "specs",
    "static",
    "to_dict",
]
