"""Checked mode: an environment that asserts its inputs with ``jax.experimental.checkify``.

The plain environments never raise inside ``jit``: an action is an index used by
arithmetic (CartPole pushes right for ``1`` and left for *anything else*, so ``5``,
``-1`` and ``0.7`` all push left; Acrobot's ``torques[a]`` clamps an index past the end
and counts a negative one from the end), and a traced params value is never validated
(``length=0.0`` passed under ``jit`` divides by zero into ``nan`` / ``inf`` observations
with ``done=False``). Host-built params are
validated on construction; values traced in ``jit`` / ``vmap`` cannot be. ``checked(env)``
is the debugging answer: the same environment, a drop-in for ``env`` wherever it is used
(``reset``, ``step``, ``step_env`` and the physics functions the agents call directly),
whose physics asserts, with :func:`jax.experimental.checkify.check`,

* that the action is an integer-valued index in ``range(env.num_actions(params))``;
* that every traced params field meets the check declared on its field
  (:func:`robust_options.envs._params.param`'s ``check``: positive, nonnegative or finite,
  and finite in all cases), read from the field metadata, never repeated per environment;
* optionally (``finite_observations=True``, the default) that every observation is finite.

A check is an effect, so the code that calls the checked environment is
*functionalized* by ``checkify.checkify``, outermost (around ``jit``, ``vmap``,
``lax.scan``, or a whole jitted ``train(key)``); it returns an error value next to the
outputs, and ``err.throw()`` raises the first failed check as a ``JaxRuntimeError``.
Called eagerly (no ``jit``) the checked environment raises at once; staged under ``jit``
without ``checkify`` it refuses to trace (checkify's "not functionalized" error), so a
check can never be silently dropped.

>>> import jax
>>> from jax.experimental import checkify
>>> from robust_options import envs
>>> from robust_options.envs.checked_mode import checked
>>> env = checked(envs.make("CartPole"))
>>> obs, state = env.reset(jax.random.key(0), env.default_params)
>>> step = checkify.checkify(jax.jit(env.step))
>>> err, out = step(jax.random.key(1), state, 5, env.default_params)
>>> print(err.get())  # doctest: +ELLIPSIS
CartPole action must be an integer index in range(2), got 5 ...
>>> short = jax.jit(lambda p, v: p.replace(length=v))(env.default_params, 0.0)  # traced
>>> err, out = step(jax.random.key(1), state, 1, short)
>>> err.throw()  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
jax...JaxRuntimeError: CartPoleParams.length must be > 0 and finite, got 0.0 ...

With valid inputs a checked step returns exactly (bit for bit) what the plain step
returns: the checks only read the inputs and outputs. Checking costs a few reductions
per call and an error value carried through the program (and, eagerly, a compiled check
per operation: seconds per step), so it is a debugging mode, not the default.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import checkify

from robust_options.envs import _params
from robust_options.envs.environment import Environment


def check_action(env: Environment, a: jax.Array, params: Any) -> None:
    """Asserts that ``a`` is an integer-valued index in ``range(env.num_actions(params))``,
    or, for a continuous environment, a finite vector of ``action_size`` reals (values
    beyond ``action_high`` are clipped by the physics, as gymnasium's are).

    Float indices are allowed through to the check (CartPole's arithmetic accepts them);
    Acrobot's table look-up refuses a float index at trace time, before any check runs.
    """
    if env.continuous:
        a = jnp.asarray(a)
        if a.shape not in ((), (env.action_size,)):
            raise ValueError(
                f"{env.name} takes {env.action_size} action reals, got shape {a.shape}"
            )
        checkify.check(jnp.all(jnp.isfinite(a)), f"{env.name} action must be finite, got {{}}", a)
        return
    n = env.num_actions(params)
    a = jnp.asarray(a)
    ok = (a == jnp.round(a)) & (a >= 0) & (a < n)
    checkify.check(
        jnp.all(ok), f"{env.name} action must be an integer index in range({n}), got {{}}", a
    )


def check_params(params: Any) -> None:
    """Asserts every traced field's declared check (:func:`_params.satisfied`) on ``params``."""
    cls = type(params)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name, ok in _params.satisfied(params).items():
        words = _params.requirement(fields[name])
        checkify.check(
            ok, f"{cls.__name__}.{name} must be {words}, got {{}}", getattr(params, name)
        )


class CheckedEnvironment(Environment):
    """``env`` with checkify assertions on its actions, params and (optionally) observations.

    The physics functions are bound methods wrapping ``env``'s; the base class builds
    ``reset`` / ``step`` / ``step_env`` from them exactly as for ``env``, so each check
    sits where the plain code reads the value: params and action in :meth:`transition`,
    params in :meth:`sample_initial` (every reset), observations in :meth:`observation`.
    """

    def __init__(self, env: Environment, finite_observations: bool = True) -> None:
        self.env = env
        self.finite_observations = finite_observations
        self.name = env.name
        self.params_type = env.params_type

    def transition(self, s: jax.Array, a: jax.Array, params: Any) -> jax.Array:
        """``env.transition`` after checking ``params`` and the action ``a``."""
        check_params(params)
        check_action(self.env, a, params)
        return self.env.transition(s, a, params)

    def observation(self, s: jax.Array, params: Any) -> jax.Array:
        """``env.observation``, checked finite when ``finite_observations``."""
        obs = self.env.observation(s, params)
        if self.finite_observations:
            checkify.check(
                jnp.all(jnp.isfinite(obs)), f"{self.name} observation is not finite: {{}}", obs
            )
        return obs

    def is_terminal(self, s: jax.Array, params: Any) -> jax.Array:
        return self.env.is_terminal(s, params)

    def reward(self, s_next: jax.Array, terminated: jax.Array, params: Any) -> jax.Array:
        return self.env.reward(s_next, terminated, params)

    def sample_initial(self, key: jax.Array, params: Any) -> jax.Array:
        """``env.sample_initial`` after checking ``params`` (so every reset checks them)."""
        check_params(params)
        return self.env.sample_initial(key, params)

    def num_actions(self, params: Any = None) -> int:
        return self.env.num_actions(params)

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def default_params(self) -> Any:
        return self.env.default_params

    def __repr__(self) -> str:
        return f"checked({self.env!r})"


def checked(env: Environment, *, finite_observations: bool = True) -> CheckedEnvironment:
    """``env`` in checked mode (see the module docstring for how to run it).

    A checked environment given again is re-wrapped around its plain one, never nested.
    """
    plain = env.env if isinstance(env, CheckedEnvironment) else env
    return CheckedEnvironment(plain, finite_observations)


__all__ = ["CheckedEnvironment", "check_action", "check_params", "checked"]
