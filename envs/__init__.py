"""Pure-JAX, parameterised environments (``robust_options.envs``).

>>> import jax
>>> from robust_options import envs
>>> env = envs.make("CartPole")
>>> params = env.default_params.replace(length=2.0)  # half-pole length, metres
>>> obs, state = env.reset(jax.random.key(0), params)
>>> obs, state, reward, done, info = env.step(jax.random.key(1), state, 1, params)
"""

from __future__ import annotations

from robust_options.envs import acrobot, cartpole, gymnasium_adapter, uncertainty
from robust_options.envs._params import field_docs, from_dict, to_dict
from robust_options.envs.acrobot import Acrobot, AcrobotParams
from robust_options.envs.cartpole import CartPole, CartPoleParams
from robust_options.envs.environment import Environment, EnvState

REGISTRY: dict[str, type[Environment]] = {"CartPole": CartPole, "Acrobot": Acrobot}


def make(name: str) -> Environment:
    """The environment registered as ``name`` (``"CartPole"`` or ``"Acrobot"``)."""
    try:
        return REGISTRY[name]()
    except KeyError:
        raise ValueError(
            f"unknown environment {name!r}; choose one of {sorted(REGISTRY)}"
        ) from None


__all__ = [
    "REGISTRY",
    "Acrobot",
    "AcrobotParams",
    "CartPole",
    "CartPoleParams",
    "EnvState",
    "Environment",
    "acrobot",
    "cartpole",
    "field_docs",
    "from_dict",
    "gymnasium_adapter",
    "make",
    "to_dict",
    "uncertainty",
]
