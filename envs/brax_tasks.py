"""brax environments as tasks of this project, their ``sys`` quantities as params.

Importing this module registers the task ``"InvertedPendulum"`` (brax's
``inverted_pendulum``: a cart on a rail balancing a pole; gymnasium's InvertedPendulum),
so a config's ``plugins=("robust_options.envs.brax_tasks",)`` or the CLI's ``--plugins
robust_options.envs.brax_tasks --tasks InvertedPendulum`` names it.
``robust_options.envs`` does not import this module (brax is an extra, ``pip install
"robust-options[brax]"``, and slow to import).

The environment is ours, built from brax's stable pieces only: the model is brax's own
``envs/assets/inverted_pendulum.xml`` loaded by ``brax.io.mjcf`` into a
``brax.base.System``, stepped by a brax pipeline (``brax.mjx.pipeline`` by default, see
"Backends"). brax's ``envs`` package (``brax.envs.inverted_pendulum``), no longer
maintained, is not used; its observation, reward, termination and reset rules are copied.

* The physical state is ``s = concat(q, qd) = [x, theta, x_dot, theta_dot]``: the
  cart's position on the slider (joint range ``[-1, 1]`` m), the pole's angle from
  upright, and their velocities. The observation is ``s`` (brax's ``(q, qd)``).
* The action is continuous, ``action_size = 1`` real in ``[-action_high,
  action_high] = [-3, 3]``, the slider motor's ``ctrlrange`` (gymnasium's action space;
  the motor's gear is 100, so 300 N at most). brax's env takes ``[-1, 1]`` and rescales;
  here the action is the control itself, clipped to the range.
* Reward 1 per step; the episode terminates when ``|theta| > 0.2`` rad (brax's rule), or
  when the state is not finite; 1000 steps at most (brax's ``episode_length``).
* Reset (brax's): ``q = init_q + U(-0.01, 0.01)``, ``qd = U(-0.01, 0.01)``.

**The control period is 0.04 s whatever the backend** (gymnasium's InvertedPendulum-v4:
timestep 0.02 s, frame skip 2). brax's env does not fix it: it uses 0.02 s x 2 frames
for the generalized and mjx pipelines but 0.005 s x 4 for spring and positional, so its
backends are different tasks. Here each backend has its own physics timestep (written into
``sys.opt.timestep``) and ``n_frames = CONTROL_PERIOD / timestep`` (:data:`TIMESTEPS`).

**Masses.** ``pole_mass`` and ``cart_mass`` (traced: an uncertainty set vmaps over them) are
the bodies' masses, as in RRLS's InvertedPendulum set; but where RRLS writes
``model.body_mass`` alone, :func:`with_body_masses` rebuilds every quantity brax and MuJoCo
derive from a body's mass, as if the xml had said ``<geom mass=...>`` (the xml's inertias
come from its geoms at uniform density, so they scale with the mass): the inertia, the
subtree masses, the inverse weights at ``qpos0`` (``body_invweight0`` / ``link.invweight``,
``dof_invweight0`` / ``dof.invweight``), ``dof_M0``, ``actuator_acc0``, ``stat.meanmass``,
``stat.meaninertia`` and the light's ``light_poscom0``. tests/test_brax_task.py checks
every leaf of the ``System`` against ``mjcf.loads`` of the edited xml, and the steps too.

**Backends** (``InvertedPendulumParams.backend``, static): ``"mjx"`` at 0.02 s x 2 (the
xml's own timestep), the default, and ``"generalized"`` at 0.01 s x 4, brax's own
pipeline, stable at that timestep (at 0.02 s it blows up at the slider's ends). brax's
spring and positional pipelines are not offered: spring keeps every link's rotational
inertia at 1, so the pole's mass never reaches its inertia. The speeds and errors of each
are in docs/benchmark-details.md ("The brax task's backends").
``mj_model`` (a static field, read by brax only to validate the model) stays the xml's.
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

try:
    from brax import kinematics
    from brax.base import System
    from brax.generalized import dynamics, mass
    from brax.generalized import pipeline as generalized_pipeline
    from brax.generalized.base import State as GeneralizedState
    from brax.io import mjcf
    from brax.mjx import pipeline as mjx_pipeline
    from etils import epath
except ImportError as err:  # the core does not need brax; say how to get it
    raise ImportError(
        f"robust_options.envs.brax_tasks needs brax ({err}); install it with "
        '`pip install "robust-options[brax]"`'
    ) from err

from robust_options.envs._params import param, params_dataclass, static
from robust_options.envs.environment import Environment
from robust_options.envs.registry import register
from robust_options.envs.tasks import TaskSpec, Uniform, linspace

XML_PATH = "envs/assets/inverted_pendulum.xml"  # inside brax's package
CONTROL_PERIOD = 0.04  # seconds per step, whatever the backend (gymnasium: 0.02 s x 2)
# The physics timestep of each backend (see the module docstring for the measurements).
TIMESTEPS = {"mjx": 0.02, "generalized": 0.01}
BACKENDS = tuple(TIMESTEPS)
_PIPELINES = {"mjx": mjx_pipeline, "generalized": generalized_pipeline}

# The xml's masses as MuJoCo computes them (inertiafromgeom, density 1000 kg/m^3): the cart
# a capsule of radius 0.1 m and half-length 0.1 m, the pole a capsule of radius 0.049 m
# from (0, 0, 0) to (0.001, 0, 0.6). Checked against mjcf.load in the tests.
DENSITY = 1000.0
CART_MASS = DENSITY * math.pi * 0.1**2 * (2 * 0.1 + 4 / 3 * 0.1)
POLE_MASS = DENSITY * math.pi * 0.049**2 * (math.hypot(0.001, 0.6) + 4 / 3 * 0.049)
ACTION_HIGH = 3.0  # the slider motor's ctrlrange, [-3, 3] (checked in the tests)


def n_frames(backend: str) -> int:
    """Physics steps per control step of ``backend``: ``CONTROL_PERIOD / TIMESTEPS``."""
    frames = round(CONTROL_PERIOD / TIMESTEPS[backend])
    if not math.isclose(frames * TIMESTEPS[backend], CONTROL_PERIOD):
        raise ValueError(f"{backend}'s timestep {TIMESTEPS[backend]} does not divide the period")
    return frames


def xml() -> str:
    """The text of brax's ``inverted_pendulum.xml``, read from brax's package."""
    return (epath.resource_path("brax") / XML_PATH).read_text()


def load_system(xml_text: str, timestep: float | None = None) -> System:
    """``brax.io.mjcf.loads(xml_text)``, its timestep replaced, without brax's warning that
    its System is no longer maintained."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Brax System, piplines", category=UserWarning)
        sys = mjcf.loads(xml_text)
    if timestep is not None:
        sys = sys.tree_replace({"opt.timestep": timestep})
    return sys


@functools.cache
def nominal_system(backend: str = "mjx") -> System:
    """The xml's system with ``backend``'s timestep (loaded once per backend, eagerly even
    when first asked for inside a trace, so that the cache holds arrays, not tracers)."""
    with jax.ensure_compile_time_eval():
        return load_system(xml(), TIMESTEPS[backend])


def _subtree_matrix(parent: np.ndarray) -> np.ndarray:
    """``D[i, j] = 1`` where body ``j`` is in body ``i``'s subtree (MuJoCo's body order:
    parents first)."""
    d = np.eye(len(parent))
    for b in range(len(parent) - 1, 0, -1):
        d[parent[b]] += d[b]
    return d


def with_body_masses(sys: System, body_mass: jax.Array) -> System:
    """``sys`` with each body's mass ``body_mass[b]`` and every quantity derived from it.

    As MuJoCo's compiler and ``mj_setConst`` derive them, for a model whose inertias come
    from its geoms at uniform density (``inertiafromgeom``): a body's inertia scales with
    its mass (its centre of mass and principal axes stay), the subtree masses are sums, and
    the constants at ``qpos0`` follow from the mass matrix ``M0 = M(qpos0)`` (brax's own
    composite-rigid-body algorithm, ``brax.generalized.mass.matrix``):
    ``dof_M0 = diag(M0)``, ``dof_invweight0 = diag(M0^-1)`` (hinge and slide joints),
    ``body_invweight0 = (tr(Jp M0^-1 Jp') / 3, tr(Jr M0^-1 Jr') / 3)`` with ``Jp, Jr``
    the body's centre-of-mass Jacobian (from brax's ``cdof``, as ``mj_jacBodyCom``),
    ``actuator_acc0 = |M0^-1 moment|``, ``stat.meanmass`` the mean body mass,
    ``stat.meaninertia = tr(M0) / nv`` and ``light_poscom0`` the light's offset from its
    subtree's centre of mass. brax's copies (``link.inertia``, ``link.invweight``,
    ``dof.invweight``) agree. Traceable: ``body_mass`` may be traced and vmapped.

    Args:
      sys: a system loaded by ``brax.io.mjcf`` (its ``mj_model`` gives the tree).
      body_mass: ``(nbody,)`` masses, the world body's (index 0) first.

    Raises:
      NotImplementedError: for a model with free or ball joints, tendons, cameras,
        equality constraints or lights on moving bodies (their constants are not rebuilt).
    """
    mj = sys.mj_model
    unsupported = {
        "free or ball joints": bool(np.any(mj.jnt_type < 2)),
        "tendons": mj.ntendon > 0,
        "cameras": mj.ncam > 0,
        "equality constraints": mj.neq > 0,
        "lights on moving bodies": bool(np.any(mj.light_bodyid != 0)),
    }
    if any(unsupported.values()):
        names = [k for k, v in unsupported.items() if v]
        raise NotImplementedError(f"with_body_masses does not rebuild the constants of {names}")
    dtype = sys.body_mass.dtype
    body_mass = jnp.asarray(body_mass, dtype)
    nominal = np.asarray(mj.body_mass)
    ratio = body_mass / jnp.asarray(np.where(nominal > 0, nominal, 1.0), dtype)
    ratio = jnp.where(jnp.asarray(nominal > 0), ratio, 0.0)
    subtree = jnp.asarray(_subtree_matrix(mj.body_parentid), dtype)
    subtreemass = subtree @ body_mass
    sys = sys.tree_replace(
        {
            "body_mass": body_mass,
            "body_inertia": sys.body_inertia * ratio[:, None],
            "body_subtreemass": subtreemass,
            "link.inertia.mass": body_mass[1:],
            "link.inertia.i": sys.link.inertia.i * ratio[1:, None, None],
        }
    )

    # The mass matrix and centre-of-mass frames at qpos0, by brax's generalized functions.
    nv = sys.qd_size()
    q0, qd0 = jnp.asarray(mj.qpos0, dtype), jnp.zeros(nv, dtype)
    x, xd = kinematics.forward(sys, q0, qd0)
    state = dynamics.transform_com(sys, GeneralizedState.init(q0, qd0, x, xd))
    m0 = mass.matrix(sys, state)
    m0_inv = jnp.linalg.inv(m0)

    # Each body's centre-of-mass Jacobian over the dofs of its ancestors (and its own).
    parents, dof_link = sys.link_parents, mj.dof_bodyid - 1
    ancestors = np.zeros((sys.num_links(), nv))
    roots = np.zeros(sys.num_links(), int)
    for link in range(sys.num_links()):
        j = link
        while j > -1:
            ancestors[link, dof_link == j], roots[link] = 1.0, j
            j = parents[j]
    com = x.vmap().do(sys.link.inertia.transform).pos  # (links, 3)
    offset = com - state.root_com[roots]
    ang, vel = state.cdof.ang, state.cdof.vel  # (nv, 3), at the root's centre of mass
    mask = jnp.asarray(ancestors, dtype)[:, :, None]
    jac_pos = (vel[None] + jnp.cross(ang[None], offset[:, None])) * mask  # (links, nv, 3)
    jac_rot = ang[None] * mask
    inv_trans = jnp.einsum("lvi,vw,lwi->l", jac_pos, m0_inv, jac_pos) / 3
    inv_rot = jnp.einsum("lvi,vw,lwi->l", jac_rot, m0_inv, jac_rot) / 3
    body_invweight0 = jnp.concatenate(
        [jnp.zeros((1, 2), dtype), jnp.stack([inv_trans, inv_rot], 1)]
    )
    dof_invweight0 = jnp.diagonal(m0_inv)

    moment = np.zeros((mj.nu, nv))  # joint transmissions (brax supports no other)
    for k in range(mj.nu):
        moment[k, mj.jnt_dofadr[mj.actuator_trnid[k, 0]]] = mj.actuator_gear[k, 0]
    actuator_acc0 = jnp.linalg.norm(jnp.asarray(moment, dtype) @ m0_inv, axis=-1)

    body_com = jnp.concatenate([jnp.zeros((1, 3), dtype), com])  # the world body's: 0
    safe = jnp.where(subtreemass > 0, subtreemass, 1.0)
    subtree_com = subtree @ (body_mass[:, None] * body_com) / safe[:, None]
    target = np.where(mj.light_targetbodyid >= 0, mj.light_targetbodyid, mj.light_bodyid)
    light_poscom0 = jnp.asarray(mj.light_pos0, dtype) - subtree_com[target]
    return sys.tree_replace(
        {
            "dof_M0": jnp.diagonal(m0),
            "dof_invweight0": dof_invweight0,
            "dof.invweight": dof_invweight0,
            "body_invweight0": body_invweight0,
            "link.invweight": body_invweight0[1:, 0],
            "actuator_acc0": actuator_acc0,
            "stat.meanmass": jnp.mean(body_mass[1:]),
            "stat.meaninertia": jnp.trace(m0) / nv,
            "light_poscom0": light_poscom0,
        }
    )


@params_dataclass
class InvertedPendulumParams:
    """Physical and episode parameters of the inverted pendulum (brax's model)."""

    pole_mass: float = param(
        POLE_MASS, check="positive", doc="mass of the pole [kg] (its inertia scales with it)"
    )
    cart_mass: float = param(
        CART_MASS, check="positive", doc="mass of the cart [kg] (its inertia scales with it)"
    )
    angle_threshold: float = param(
        0.2, check="positive", doc="|pole angle| that ends the episode [rad]"
    )
    reset_noise: float = param(
        0.01, check="nonnegative", doc="initial q - init_q and qd ~ U(-reset_noise, reset_noise)"
    )
    max_steps_in_episode: int = param(
        1000, check="positive", dtype="int", doc="time limit (truncation) [steps]"
    )
    backend: str = static(
        "mjx", choices=BACKENDS, doc="brax pipeline (each at its timestep; period 0.04 s)"
    )


def system(params: InvertedPendulumParams) -> System:
    """The brax ``System`` of ``params`` (its backend's timestep, its masses)."""
    sys = nominal_system(params.backend)
    names = [sys.mj_model.body(i).name for i in range(sys.mj_model.nbody)]
    masses = {"cart": params.cart_mass, "pole": params.pole_mass}
    dtype = sys.body_mass.dtype
    body_mass = jnp.stack(
        [
            jnp.asarray(masses[n], dtype) if n in masses else sys.body_mass[i]
            for i, n in enumerate(names)
        ]
    )
    return with_body_masses(sys, body_mass)


def step_system(sys: System, s: jax.Array, a: jax.Array, backend: str = "mjx") -> jax.Array:
    """One control step of system ``sys``: ``n_frames(backend)`` steps of ``backend``'s
    pipeline from ``s = concat(q, qd)`` (``pipeline.init(sys, q, qd)`` first) under the
    control ``a``, clipped to ``[-ACTION_HIGH, ACTION_HIGH]``; returns ``concat(q', qd')``.
    ``sys`` should carry ``backend``'s timestep (:func:`nominal_system`, :func:`system`)."""
    pipeline = _PIPELINES[backend]
    nq = sys.q_size()
    ctrl = jnp.clip(jnp.reshape(jnp.asarray(a, s.dtype), (1,)), -ACTION_HIGH, ACTION_HIGH)
    state = pipeline.init(sys, s[:nq], s[nq:])

    def frame(state: Any, _: None) -> tuple[Any, None]:
        return pipeline.step(sys, state, ctrl), None

    state, _ = jax.lax.scan(frame, state, None, n_frames(backend))
    return jnp.concatenate([state.q, state.qd]).astype(s.dtype)


def transition(s: jax.Array, a: jax.Array, params: InvertedPendulumParams) -> jax.Array:
    """One control step (0.04 s) of the model ``params``: :func:`step_system` of
    ``system(params)``.

    Args:
      s: ``concat(q, qd) = [x, theta, x_dot, theta_dot]``.
      a: the motor's control, a vector of length 1 (a scalar is accepted too), clipped to
        ``[-3, 3]``.
      params: one model (vmap over a batch of params for many models).
    """
    return step_system(system(params), s, a, params.backend)


def observation(s: jax.Array, params: InvertedPendulumParams) -> jax.Array:
    """brax's observation, ``concat(q, qd)`` (float32)."""
    del params
    return s.astype(jnp.float32)


def is_terminal(s: jax.Array, params: InvertedPendulumParams) -> jax.Array:
    """The pole fell past ``angle_threshold`` (brax's ``|q[1]| > 0.2``), or the state is not
    finite."""
    return (jnp.abs(s[1]) > params.angle_threshold) | ~jnp.all(jnp.isfinite(s))


def reward(s_next: jax.Array, terminated: jax.Array, params: InvertedPendulumParams) -> jax.Array:
    """1 for every step, the terminating one included (brax's reward)."""
    del s_next, terminated, params
    return jnp.float32(1.0)


def sample_initial(key: jax.Array, params: InvertedPendulumParams) -> jax.Array:
    """brax's reset: ``q = init_q + U(-noise, noise)``, ``qd = U(-noise, noise)``."""
    init_q = np.asarray(nominal_system(params.backend).init_q)
    start = jnp.asarray(np.concatenate([init_q, np.zeros_like(init_q)]))
    noise = jax.random.uniform(key, start.shape, start.dtype, minval=-1.0, maxval=1.0)
    return start + noise * params.reset_noise


class InvertedPendulum(Environment[InvertedPendulumParams]):
    """brax's inverted pendulum with its masses as params; see the module docstring."""

    name = "InvertedPendulum"
    params_type = InvertedPendulumParams
    continuous = True
    action_size = 1
    action_high = ACTION_HIGH
    observation_size = 4
    transition = staticmethod(transition)
    observation = staticmethod(observation)
    is_terminal = staticmethod(is_terminal)
    reward = staticmethod(reward)
    sample_initial = staticmethod(sample_initial)

    @staticmethod
    def num_actions(params: InvertedPendulumParams | None = None) -> int:
        """Refused: the actions are continuous."""
        del params
        raise ValueError(
            "InvertedPendulum's actions are continuous (a force vector of action_size=1 real "
            f"in [-action_high, action_high] = [-{ACTION_HIGH}, {ACTION_HIGH}]), so it has "
            "no num_actions"
        )


# The task: the pole's mass varies over 1-49 kg (nominal 5.02), uniformly; its default box
# is pole mass x cart mass, the cart's range RRLS's (1-11 kg; RRLS's pole range is 1-31).
# Measured on the grid (mean return of 16 episodes): an LQR tuned at the nominal model
# balances for all 1000 steps from 1 to 33 kg, for 290 at 41 kg and 117 at 49 kg (at the
# nominal cart; 251 and 111 at an 11 kg cart, 197 at 49 kg on a 6 kg one, and 10 at 1 kg
# on a 1 kg cart); an LQR tuned at each model balances in every one of those models (all
# are feasible). Random actions fall in about 5 steps, no action in 15-80. So the range
# runs from easy to hard for a policy that does not adapt, and stays feasible.
TASK = TaskSpec(
    name="InvertedPendulum",
    params_type=InvertedPendulumParams,
    field="pole_mass",
    unit="kg",
    range=(1.0, 49.0),
    distribution=Uniform(1.0, 49.0),
    grid=linspace(1.0, 49.0, 7),
    solved=900.0,  # 90% of the 1000-step episode
    reward_per_step=1.0,
    box=(("pole_mass", 1.0, 49.0), ("cart_mass", 1.0, 11.0)),
)

register(InvertedPendulum, TASK)


__all__ = [
    "ACTION_HIGH",
    "BACKENDS",
    "CART_MASS",
    "CONTROL_PERIOD",
    "POLE_MASS",
    "TASK",
    "TIMESTEPS",
    "InvertedPendulum",
    "InvertedPendulumParams",
    "load_system",
    "n_frames",
    "nominal_system",
    "step_system",
    "system",
    "transition",
    "with_body_masses",
]
