"""Pure-JAX, parameterised environments (``robust_options.envs``).

>>> import jax
>>> from robust_options import envs
>>> env = envs.make("CartPole")
>>> params = env.default_params.replace(length=2.0)  # half-pole length, metres
>>> obs, state = env.reset(jax.random.key(0), params)
>>> obs, state, reward, done, info = env.step(jax.random.key(1), state, 1, params)

The adapters are imported on first use, so importing this package imports neither
gymnasium nor brax: ``envs.gymnasium_adapter`` and ``envs.brax_adapter`` (attributes or
imports) load them. The gymnasium ids (``robust_options/CartPole-v0``, ...) are
registered as soon as both this package and gymnasium are imported, in either order;
see :mod:`robust_options.envs.gymnasium_adapter`.

The task names resolve in :mod:`.registry` (``make``, ``register``, ``REGISTRY``,
``TASKS``, re-exported here); the uncertainty sets are :mod:`.sets` (finite),
:mod:`.boxes` (continuous) and :mod:`.specs` (the one text grammar that names either).
A task of one's own declares its params with ``params_dataclass`` and ``param`` (or
``static``), re-exported here from :mod:`._params`, and describes itself in a
:class:`TaskSpec`.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from collections.abc import Sequence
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


class _RegisterAfterGymnasium(importlib.abc.MetaPathFinder):
    """Registers our gymnasium ids right after gymnasium itself has been imported.

    It finds nothing itself: on ``import gymnasium`` it asks the other finders for
    gymnasium's spec and wraps that one loader's ``exec_module`` so that, once gymnasium's
    ``__init__`` has run, :mod:`.gymnasium_adapter` is imported (which registers the ids)
    and this finder leaves ``sys.meta_path``. Any other name costs one comparison.
    """

    def __init__(self) -> None:
        self._finding = False

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname != "gymnasium" or self._finding:
            return None
        self._finding = True  # find_spec below walks sys.meta_path, this finder included
        try:
            spec = importlib.util.find_spec(fullname)
        finally:
            self._finding = False
        loader = spec.loader if spec is not None else None
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        exec_module = loader.exec_module

        def exec_then_register(module: ModuleType) -> None:
            exec_module(module)
            if self in sys.meta_path:
                sys.meta_path.remove(self)
            try:
                importlib.import_module(f"{__name__}.gymnasium_adapter")
            except Exception as err:  # a broken adapter must not break `import gymnasium`
                warnings.warn(
                    f"robust_options.envs could not register its gymnasium ids: {err!r}",
                    RuntimeWarning,
                    stacklevel=2,
                )

        loader.exec_module = exec_then_register  # this spec's own loader instance only
        return spec


def _register_with_gymnasium() -> None:
    """Registers the gymnasium ids now if gymnasium is imported, else once it is."""
    if "gymnasium" in sys.modules:
        importlib.import_module(f"{__name__}.gymnasium_adapter")
    elif not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterGymnasium())


_register_with_gymnasium()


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
