"""Adding your own task: gymnasium's MountainCar as a robust-options environment.

A worked example of an environment defined *outside* the package. Importing this module
registers it, so every tool that takes a task name accepts ``"MountainCar"``::

    python train.py --plugins examples.mountain_car --tasks MountainCar --algo dr-worst
    python eval_sweep.py runs/<run>          # the run's config names the plugin
    python hparam_search.py --plugins examples.mountain_car --tasks MountainCar ...

Three pieces make a task (see the README's "Add your own environment"):

1. a params dataclass (:func:`~robust_options.envs.params_dataclass`): every
   physical constant a traced, validated field, so an uncertainty set is a batch of them;
2. an :class:`~robust_options.envs.Environment` subclass: five pure functions of
   ``(state, action, params)``; ``reset``/``step`` (auto-reset, time limit) come with it;
3. a :class:`~robust_options.envs.TaskSpec`: which field is uncertain, its range and
   sampling distribution, the evaluation grid and the solved threshold.

The physics is gymnasium's ``MountainCar-v0`` (Moore 1990; Sutton and Barto 2018,
example 10.1), one step checked against it in ``tests/test_custom_task.py``. The uncertain
field is the engine's ``force``: a weaker engine needs more swings to climb out.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from robust_options import envs
from robust_options.envs import param, params_dataclass
from robust_options.envs.tasks import TaskSpec, Uniform, linspace


@params_dataclass
class MountainCarParams:
    """Physical and episode parameters of MountainCar (gymnasium's names; unitless)."""

    force: float = param(0.001, check="nonnegative", doc="engine acceleration per step")
    gravity: float = param(0.0025, check="nonnegative", doc="gravity's pull along the hill")
    max_speed: float = param(0.07, check="positive", doc="speed limit per step")
    min_position: float = param(-1.2, doc="left wall (the car stops there)")
    max_position: float = param(0.6, doc="right end of the track")
    goal_position: float = param(0.5, doc="position that ends the episode")
    max_steps_in_episode: int = param(
        200, check="positive", dtype="int", doc="time limit (truncation) [steps]"
    )


TASK = TaskSpec(
    name="MountainCar",
    params_type=MountainCarParams,
    field="force",
    unit="per step",
    range=(0.0007, 0.0013),
    distribution=Uniform(0.0007, 0.0013),
    grid=linspace(0.0007, 0.0013, 7),
    solved=-110.0,  # gymnasium's reward threshold of MountainCar-v0
    reward_per_step=-1.0,
)


def transition(s: jax.Array, a: jax.Array, params: MountainCarParams) -> jax.Array:
    """One step of gymnasium's ``MountainCarEnv.step``: ``s = [position, velocity]``,
    actions 0 (accelerate left), 1 (coast), 2 (accelerate right)."""
    position, velocity = s[0], s[1]
    push = (jnp.clip(a, 0, 2) - 1).astype(s.dtype)
    velocity = velocity + push * params.force - jnp.cos(3 * position) * params.gravity
    velocity = jnp.clip(velocity, -params.max_speed, params.max_speed)
    position = jnp.clip(position + velocity, params.min_position, params.max_position)
    velocity = jnp.where((position == params.min_position) & (velocity < 0), 0.0, velocity)
    return jnp.stack([position, velocity]).astype(s.dtype)


def is_terminal(s: jax.Array, params: MountainCarParams) -> jax.Array:
    """The car reached the flag (gymnasium's ``goal_velocity`` = 0)."""
    return (s[0] >= params.goal_position) & (s[1] >= 0)


def observation(s: jax.Array, params: MountainCarParams) -> jax.Array:
    """Fully observed: position and velocity (float32)."""
    del params
    return s.astype(jnp.float32)


def reward(s_next: jax.Array, terminated: jax.Array, params: MountainCarParams) -> jax.Array:
    """-1 for every step, the one reaching the goal included."""
    del s_next, terminated, params
    return jnp.float32(-1.0)


def sample_initial(key: jax.Array, params: MountainCarParams) -> jax.Array:
    """Position uniform in ``[-0.6, -0.4)``, at rest."""
    del params
    position = jax.random.uniform(key, (), jnp.result_type(float), -0.6, -0.4)
    return jnp.stack([position, jnp.zeros_like(position)])


class MountainCar(envs.Environment[MountainCarParams]):
    """MountainCar with explicit params; see the module docstring."""

    name = "MountainCar"
    params_type = MountainCarParams
    observation_size = 2
    transition = staticmethod(transition)
    observation = staticmethod(observation)
    is_terminal = staticmethod(is_terminal)
    reward = staticmethod(reward)
    sample_initial = staticmethod(sample_initial)

    @staticmethod
    def num_actions(params: MountainCarParams | None = None) -> int:
        """Three actions: accelerate left (0), coast (1), accelerate right (2)."""
        del params
        return 3


envs.register(MountainCar, TASK)
