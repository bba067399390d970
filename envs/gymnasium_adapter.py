"""Our functional environments as ``gymnasium.Env`` objects, registered with gymnasium.

Importing this module registers one gymnasium id per environment (``robust_options.envs``
itself does not import gymnasium); gymnasium's ``module:id`` form imports it for you.
Physical parameters are keyword arguments of ``gymnasium.make``, with the names of the
params dataclass:

>>> import gymnasium
>>> env = gymnasium.make(
...     "robust_options.envs.gymnasium_adapter:robust_options/CartPole-v0", length=2.0
... )  # half-pole length [m]
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

The defaults are our ``default_params`` (the paper's settings: 200-step CartPole,
two-action Acrobot); gymnasium's ``Acrobot-v1`` is ``torques=(-1.0, 0.0, 1.0)`` and its
``CartPole-v1`` is ``max_steps_in_episode=500``.

Design choices:

* **Time limit, in one place**: the environment itself reports ``truncated`` when an
  episode reaches ``params.max_steps_in_episode`` (the functional ``step_env``'s flag).
  The ids are registered without ``max_episode_steps``, so gymnasium adds no
  ``TimeLimit``; change the limit with ``max_steps_in_episode=...``. (Passing gymnasium's
  own ``max_episode_steps=`` to ``make`` would add a second limit on top.)
* **Seeding**: the only randomness is the reset draw. Its JAX key is drawn from
  gymnasium's ``np_random``, so ``reset(seed=s)`` is reproducible and a later
  ``reset()`` continues the same stream, as gymnasium's own environments do.
* **Compilation**: ``reset`` and ``step`` are jitted once per environment instance; the
  action is converted to int32 on the host so its type never changes between calls.
* **Rendering**: not supported; ``render_mode`` must be ``None``.

``info`` holds ``"physics"``, the physical state ``s`` (``EnvState.physics``): the
observation of Acrobot is not its state, and the robust backup needs the state.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

# The package may be partly initialised when its __init__ imports this module (gymnasium
# was imported first); ``envs.make`` is looked up only when an environment is built.
from robust_options import envs
from robust_options.envs import check_single_model
from robust_options.envs.environment import Environment, EnvState

GYMNASIUM_IDS: dict[str, str] = {
    "robust_options/CartPole-v0": "CartPole",
    "robust_options/Acrobot-v0": "Acrobot",
}


def observation_space(env: Environment, params: Any) -> spaces.Box:
    """The observation bounds of gymnasium's ``CartPole-v1`` / ``Acrobot-v1``.

    CartPole: twice the termination thresholds for position and angle (so a terminal
    observation is still inside), unbounded velocities. Acrobot: cos and sin in [-1, 1],
    velocities within their clip values.
    """
    if env.name == "CartPole":
        high = [2 * params.x_threshold, np.inf, 2 * params.theta_threshold_radians, np.inf]
    elif env.name == "Acrobot":
        high = [1.0, 1.0, 1.0, 1.0, params.max_vel_1, params.max_vel_2]
    else:
        raise ValueError(f"no gymnasium observation space is defined for {env.name!r}")
    high = np.array([float(h) for h in high], dtype=np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


class GymnasiumEnv(gymnasium.Env[np.ndarray, np.int64]):
    """One of our functional environments, with fixed params, as a ``gymnasium.Env``.

    Args:
      env_name: a name of ``robust_options.envs.make`` (``"CartPole"``, ``"Acrobot"``).
      render_mode: must be ``None`` (no rendering).
      **params: fields of the environment's params dataclass that differ from its
        ``default_params``; an unknown name or a non-physical value raises ``ValueError``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, env_name: str, render_mode: str | None = None, **params: Any) -> None:
        if render_mode is not None:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported; only None (no rendering)"
            )
        self.env = envs.make(env_name)
        self.params = self.env.default_params.replace(**params)
        check_single_model(self.params)
        self.action_space = spaces.Discrete(self.env.num_actions(self.params))
        self.observation_space = observation_space(self.env, self.params)
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step_env)
        self._state: EnvState | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts an episode from a draw of the reset distribution (``options`` unused)."""
        del options
        super().reset(seed=seed)
        words = self.np_random.integers(0, 2**32, size=2, dtype=np.uint32)
        key = jax.random.wrap_key_data(words, impl="threefry2x32")
        obs, self._state = self._reset(key, self.params)
        obs, physics = jax.device_get((obs, self._state.physics))
        return np.array(obs), {"physics": np.array(physics)}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One step: ``(obs, reward, terminated, truncated, info)``; no auto-reset."""
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in the action space {self.action_space}")
        obs, self._state, reward, terminated, truncated = self._step(
            self._state, np.asarray(action, dtype=np.int32), self.params
        )
        obs, physics, reward, terminated, truncated = jax.device_get(
            (obs, self._state.physics, reward, terminated, truncated)
        )
        info = {"physics": np.array(physics)}
        return np.array(obs), float(reward), bool(terminated), bool(truncated), info


def register() -> None:
    """Registers every id of ``GYMNASIUM_IDS`` with gymnasium (once; safe to repeat)."""
    for env_id, env_name in GYMNASIUM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point=f"{__name__}:GymnasiumEnv",
                kwargs={"env_name": env_name},
                max_episode_steps=None,  # the env reports its own truncation (see above)
            )


register()

__all__ = ["GYMNASIUM_IDS", "GymnasiumEnv", "check_single_model", "observation_space", "register"]
