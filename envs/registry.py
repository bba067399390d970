"""The task registry: which environments and tasks a name resolves to.

:data:`REGISTRY` maps a task name to its :class:`Environment` subclass and :data:`TASKS`
to its :class:`TaskSpec`; :func:`register` adds a task defined outside the package and
:func:`make` builds one. It is a module of its own, below the uncertainty sets and the
spec grammar, so that they resolve task names without importing the package
``robust_options.envs`` (which imports them); the package re-exports all four names.
"""

from __future__ import annotations

from robust_options.envs import acrobot, cartpole, pendulum
from robust_options.envs.acrobot import Acrobot
from robust_options.envs.cartpole import CartPole
from robust_options.envs.environment import Environment
from robust_options.envs.pendulum import Pendulum
from robust_options.envs.tasks import TaskSpec

REGISTRY: dict[str, type[Environment]] = {
    "CartPole": CartPole,
    "Acrobot": Acrobot,
    "Pendulum": Pendulum,  # continuous actions (Pendulum.continuous)
}
TASKS: dict[str, TaskSpec] = {t.name: t for t in (cartpole.TASK, acrobot.TASK, pendulum.TASK)}


def register(env_type: type[Environment], task: TaskSpec) -> None:
    """Makes a task defined outside the package known to everything that takes a task name.

    ``env_type`` (an :class:`Environment` subclass, registered under ``env_type.name``)
    and its :class:`TaskSpec` (uncertain field, range, distribution, evaluation grid,
    solved threshold) are added to :data:`REGISTRY` and :data:`TASKS`, so ``make``, the
    uncertainty sets, the deep agents, the sweeps and the search accept the name. A name
    already registered to a different class is refused (registering the same pair again,
    as a re-imported module does, is a no-op). The deep agents' ``plugins`` field names
    the modules that call this, so saved runs find their tasks again.
    """
    if not (isinstance(env_type, type) and issubclass(env_type, Environment)):
        raise ValueError(f"register needs an Environment subclass, got {env_type!r}")
    name = getattr(env_type, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"{env_type.__name__} needs a class attribute `name` (a string)")
    if not isinstance(task, TaskSpec) or task.name != name:
        raise ValueError(f"register({name!r}) needs a TaskSpec named {name!r}, got {task!r}")
    if task.params_type is not env_type.params_type:
        raise ValueError(
            f"{name}'s TaskSpec describes {task.params_type.__name__}, but the environment's "
            f"params are {env_type.params_type.__name__}"
        )
    known = REGISTRY.get(name)
    if known is not None and known is not env_type:
        raise ValueError(f"a task named {name!r} is already registered ({known.__module__})")
    REGISTRY[name], TASKS[name] = env_type, task


def make(name: str) -> Environment:
    """The environment registered as ``name`` (``"CartPole"``, ``"Acrobot"``, ``"Pendulum"``
    or one added by :func:`register`)."""
    try:
        return REGISTRY[name]()
    except KeyError:
        raise ValueError(
            f"unknown environment {name!r}; choose one of {sorted(REGISTRY)}"
        ) from None


def task_spec(name: str, what: str) -> TaskSpec:
    """``TASKS[name]``, else a ``ValueError`` saying that there is no ``what`` for it."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"no {what} for {name!r}; choose one of {sorted(TASKS)}") from None
