"""brax's inverted pendulum as a task (envs/brax_tasks.py): the masses reach every quantity
brax derives from them (against ``mjcf.loads`` of the edited xml, leaf by leaf and step by
step, at the slider's limit too), one control period for every backend, vmap over models,
the episode rules, the registration, and the mujoco bound of the ``brax`` extra.

Compilations are the cost here (seconds each): the jitted functions are algorithm once per
module and shared; the reference systems share one compiled step (see :func:`rollout`)."""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("brax")

import jax
import jax.numpy as jnp
from packaging.requirements import Requirement

from robust_options import envs
from robust_options.envs import _params, brax_tasks, tasks
from robust_options.envs.brax_tasks import (
    CART_MASS,
    CONTROL_PERIOD,
    POLE_MASS,
    InvertedPendulum,
    InvertedPendulumParams,
)


def forget_task() -> None:
    envs.REGISTRY.pop("InvertedPendulum", None)
    envs.TASKS.pop("InvertedPendulum", None)


# Importing brax_tasks registered its task, at collection; other modules' tests check the
# registry's contents (test_tasks.py), so the task is known only while this module's tests
# run (the fixture below). test_registration_and_task checks the import's registration.
forget_task()


@pytest.fixture(scope="module", autouse=True)
def registered():
    envs.register(InvertedPendulum, brax_tasks.TASK)
    yield
    forget_task()


ROOT = Path(__file__).resolve().parent.parent
STEPS = 5  # control steps of each compared trajectory
# The leaves of a System that a body's mass changes (mjcf.loads of an edited xml).
DERIVED = {
    ".body_mass",
    ".body_inertia",
    ".body_subtreemass",
    ".body_invweight0",
    ".dof_invweight0",
    ".dof_M0",
    ".actuator_acc0",
    ".light_poscom0",
    ".stat.meanmass",
    ".stat.meaninertia",
    ".link.inertia.mass",
    ".link.inertia.i",
    ".link.invweight",
    ".dof.invweight",
}
MODELS = [(15.0, CART_MASS), (POLE_MASS, 2.0), (1.0, 11.0)]  # (pole_mass, cart_mass)


def edited_system(pole_mass: float, cart_mass: float, backend: str = "mjx"):
    """``mjcf.loads`` of brax's xml with the geoms' masses written in (``<geom mass=>``),
    at the backend's timestep: brax's and MuJoCo's own derivation of every quantity."""
    text = brax_tasks.xml()
    text, n_pole = re.subn(r'(<geom[^>]*name="cpole")', rf'\1 mass="{pole_mass!r}"', text)
    text, n_cart = re.subn(r'(<geom name="cart")', rf'\1 mass="{cart_mass!r}"', text)
    assert n_pole == n_cart == 1
    return brax_tasks.load_system(text, brax_tasks.TIMESTEPS[backend])


def leaves(sys) -> dict[str, np.ndarray]:
    return {
        jax.tree_util.keystr(p): np.asarray(v) for p, v in jax.tree_util.tree_leaves_with_path(sys)
    }


def states() -> jnp.ndarray:
    """Ordinary states, and states with the cart at either end of the slider (joint range
    [-1, 1] m) moving into it, or held there by the action (see :func:`actions`)."""
    return jnp.array(
        [
            [0.0, 0.05, 0.2, -0.3],
            [0.3, -0.1, -0.5, 0.4],
            [1.0, 0.05, 0.6, 0.0],  # at the right end, moving into it
            [-1.0, -0.1, -0.6, 0.2],  # at the left end, moving into it
            [0.99, 0.0, 0.0, 0.0],  # next to it, pushed into it
            [-1.0, 0.1, 0.0, -0.2],  # at it, pushed into it
        ]
    )


def actions() -> jnp.ndarray:
    a = jnp.array([[0.5], [-1.0], [2.0], [-3.0], [3.0], [-2.5]])
    return jnp.broadcast_to(a, (STEPS, *a.shape))


@jax.jit
def rollout(sys, s0, acts):
    """``STEPS`` control steps of ``sys`` (mjx) from each of the states ``s0``: one compiled
    program for every system of the same structure."""

    def one(s, a):
        s = brax_tasks.step_system(sys, s, a, "mjx")
        return s, s

    per_state = lambda s, a: jax.lax.scan(one, s, a)[1]
    return jax.vmap(per_state, in_axes=(0, 1), out_axes=1)(s0, acts)


def comparable(sys, nominal):
    """``sys`` with the nominal's ``mj_model`` (a static field that brax reads only to
    validate the model), so that :func:`rollout` compiles once for all of them."""
    return sys.replace(mj_model=nominal.mj_model)


@pytest.fixture(scope="module")
def nominal():
    return brax_tasks.nominal_system("mjx")


@pytest.fixture(scope="module")
def algorithm():
    """``jax.jit(brax_tasks.system)``: our systems, one per model (one compilation)."""
    return jax.jit(brax_tasks.system)


def test_the_mujoco_bound_of_the_brax_extra_holds() -> None:
    """brax 0.14's pipelines other than mjx fail on mujoco 4 (MjModel has no geom_solmix):
    the ``brax`` extra bounds mujoco and mujoco-mjx below 4, and what is installed meets it."""
    pyproject = ROOT / "pyproject.toml"
    if pyproject.exists() and sys.version_info >= (3, 11):
        import tomllib

        extra = tomllib.loads(pyproject.read_text())["project"]["optional-dependencies"]["brax"]
    else:  # an installed package: its metadata
        metadata = importlib.metadata.requires("robust-options") or []
        extra = [r.split(";")[0] for r in metadata if re.search(r"extra\s*==\s*.brax.", r)]
    requirements = {Requirement(r).name: Requirement(r) for r in extra}
    for name in ("mujoco", "mujoco-mjx"):
        assert name in requirements, f"the brax extra does not bound {name}: {extra}"
        assert "4.0" not in requirements[name].specifier, requirements[name]
        installed = importlib.metadata.version(name)
        assert requirements[name].specifier.contains(installed), (name, installed)


def test_model_constants_and_one_control_period(nominal) -> None:
    """The defaults are the xml's masses; the action bound is the motor's ctrlrange; every
    backend steps 0.04 s of its own timestep per control step."""
    mj = nominal.mj_model
    cart, pole = mj.body("cart").id, mj.body("pole").id
    np.testing.assert_allclose(mj.body_mass[[cart, pole]], [CART_MASS, POLE_MASS], rtol=1e-9)
    np.testing.assert_array_equal(nominal.actuator.ctrl_range, [[-3.0, 3.0]])
    assert InvertedPendulum.action_high == 3.0 and InvertedPendulum.continuous
    np.testing.assert_array_equal(nominal.init_q, [0.0, 0.0])
    np.testing.assert_allclose(nominal.dof.limit[0][0], -1.0)  # the slider's range
    for backend in brax_tasks.BACKENDS:
        frames = brax_tasks.n_frames(backend)
        assert frames * brax_tasks.TIMESTEPS[backend] == pytest.approx(CONTROL_PERIOD)
    for backend in ("mjx", "generalized"):
        timestep = brax_tasks.nominal_system(backend).opt.timestep
        assert float(timestep) == pytest.approx(brax_tasks.TIMESTEPS[backend])


@pytest.mark.parametrize("pole_mass, cart_mass", MODELS)
def test_system_equals_mjcf_loads_of_the_edited_xml(
    nominal, algorithm, pole_mass, cart_mass
) -> None:
    """Every leaf of our system equals brax's own for the xml with those masses written in;
    the leaves that the masses change are exactly :data:`DERIVED`, so a mass replaced alone
    would leave the others stale."""
    params = InvertedPendulumParams(pole_mass=pole_mass, cart_mass=cart_mass)
    reference = edited_system(pole_mass, cart_mass)
    ours, theirs, before = leaves(algorithm(params)), leaves(reference), leaves(nominal)
    assert ours.keys() == theirs.keys()
    for name, value in theirs.items():
        np.testing.assert_allclose(ours[name], value, rtol=1e-5, atol=1e-7, err_msg=name)
    changed = {n for n, v in theirs.items() if not np.allclose(v, before[n], rtol=1e-6)}
    assert changed == DERIVED


def test_steps_equal_brax_pipeline_steps_of_the_edited_xml(nominal, algorithm) -> None:
    """Trajectories of our systems equal those of the edited xml's, from ordinary states and
    at the slider's limit; a heavier pole changes them as brax's own system does."""
    s0, acts = states(), actions()
    nominal_run = np.asarray(rollout(nominal, s0, acts))
    for pole_mass, cart_mass in MODELS:
        params = InvertedPendulumParams(pole_mass=pole_mass, cart_mass=cart_mass)
        ours = np.asarray(rollout(algorithm(params), s0, acts))
        theirs = np.asarray(
            rollout(comparable(edited_system(pole_mass, cart_mass), nominal), s0, acts)
        )
        assert np.isfinite(theirs).all()
        np.testing.assert_allclose(ours, theirs, rtol=1e-4, atol=1e-5)
        assert np.abs(theirs - nominal_run).max() > 1e-2  # the masses reach the physics
    # the slider's limit holds: a cart moving into an end bounces back, and none passes it
    # by more than the soft constraint's give (without it, x would pass 1.04 in one step)
    first = nominal_run[0]
    assert np.all(np.sign(first[2:4, 2]) == -np.sign(np.asarray(s0)[2:4, 2]))
    assert np.abs(nominal_run[:, 2:, 0]).max() < 1.02


def test_transition_vmaps_over_models(algorithm) -> None:
    """Each lane of a transition vmapped over states, actions and models equals that
    model's own (unbatched) step."""
    s, a = states(), actions()[0]
    pole, cart = [1.0, 3.0, POLE_MASS, 12.0, 30.0, 49.0], [1.0, 11.0, CART_MASS, 5.0, 2.0, 8.0]
    params = _params.batched(InvertedPendulumParams(), len(pole), pole_mass=pole, cart_mass=cart)
    lanes = np.asarray(jax.jit(jax.vmap(brax_tasks.transition))(s, a, params))
    assert np.isfinite(lanes).all()
    for i in range(len(pole)):
        one = InvertedPendulumParams(pole_mass=pole[i], cart_mass=cart[i])
        alone = np.asarray(rollout(algorithm(one), s, actions()))[0, i]  # its first step
        np.testing.assert_allclose(lanes[i], alone, rtol=1e-5, atol=1e-6)
    assert len({tuple(np.round(lane, 5)) for lane in lanes}) == len(pole)


def test_the_control_period_is_physical_and_the_same_for_mjx_and_generalized(nominal) -> None:
    """A cart gliding at 0.5 m/s (pole upright, no force) moves 0.5 x 0.04 m in one step,
    less the joint damping's small loss, under both accurate backends; they agree."""
    s, acts = states().at[4].set(jnp.array([0.0, 0.0, 0.5, 0.0])), actions().at[:, 4].set(0.0)
    by_mjx = np.asarray(rollout(nominal, s, acts))[0]
    system = brax_tasks.nominal_system("generalized")
    step = jax.vmap(lambda s, a: brax_tasks.step_system(system, s, a, "generalized"))
    by_generalized = np.asarray(jax.jit(step)(s, acts[0]))
    for out in (by_mjx, by_generalized):
        assert out[4, 0] == pytest.approx(0.5 * CONTROL_PERIOD, rel=0.01)
        assert out[4, 1] == pytest.approx(0.0, abs=1e-3)  # the pole's com is 0.5 mm aside
    free = [0, 1, 4]  # away from the slider's ends, where the two differ most
    change = np.abs(by_mjx[free] - np.asarray(s)[free]).max()
    np.testing.assert_allclose(by_generalized[free], by_mjx[free], atol=0.05 * change)


def test_episode_rules() -> None:
    """Termination past 0.2 rad or on a non-finite state, reward 1, brax's reset noise, the
    observation (q, qd), a refused num_actions."""
    env = envs.make("InvertedPendulum")
    p = env.default_params
    terminal = lambda s: bool(env.is_terminal(jnp.array(s), p))
    assert not terminal([0.9, 0.19, 5.0, -5.0]) and not terminal([0.0, -0.19, 0.0, 0.0])
    assert terminal([0.0, 0.21, 0.0, 0.0]) and terminal([0.0, -0.21, 0.0, 0.0])
    assert terminal([0.0, 0.0, np.nan, 0.0]) and terminal([np.inf, 0.0, 0.0, 0.0])
    assert bool(env.is_terminal(jnp.array([0.0, 0.15, 0.0, 0.0]), p.replace(angle_threshold=0.1)))
    assert float(env.reward(jnp.zeros(4), jnp.array(False), p)) == 1.0
    draws = jax.vmap(lambda k: env.sample_initial(k, p))(jax.random.split(jax.random.key(0), 512))
    assert draws.shape == (512, 4) and float(jnp.abs(draws).max()) <= 0.01
    assert float(jnp.abs(draws).max()) > 0.009 and abs(float(draws.mean())) < 1e-3
    obs, state = env.reset(jax.random.key(1), p)
    np.testing.assert_array_equal(obs, state.physics)
    assert obs.dtype == jnp.float32 and obs.shape == (env.observation_size,)
    assert p.max_steps_in_episode == 1000 and env.action_size == 1
    with pytest.raises(ValueError, match="continuous"):
        env.num_actions(p)


def test_registration_and_task() -> None:
    """The task and its spec; ``robust_options.envs`` imports neither brax nor this module,
    and importing the module as a plugin registers the task."""
    # The module's fixture registers brax_tasks.TASK itself, so here the registry holds what
    # the fixture put there: the spec is checked against hand values, and what importing
    # the module registers, in a fresh process (below).
    task = brax_tasks.TASK
    assert (task.name, task.params_type, task.field, task.unit) == (
        "InvertedPendulum", InvertedPendulumParams, "pole_mass", "kg"
    )  # fmt: skip
    assert task.range == (1.0, 49.0) and task.distribution == tasks.Uniform(1.0, 49.0)
    assert task.grid == (1.0, 9.0, 17.0, 25.0, 33.0, 41.0, 49.0)  # every 8 kg
    assert task.solved == 900.0 and task.reward_per_step == 1.0
    assert dict((n, (lo, hi)) for n, lo, hi in task.box) == {
        "pole_mass": task.range,
        "cart_mass": (1.0, 11.0),
    }
    assert task.range[0] < POLE_MASS < task.range[1]
    code = """
import sys
import robust_options.envs as e
from robust_options import config
assert "brax" not in sys.modules and "robust_options.envs.brax_tasks" not in sys.modules
assert "InvertedPendulum" not in e.REGISTRY
config.import_plugin("robust_options.envs.brax_tasks")  # as a config's plugins=(...) does
import robust_options.envs.brax_tasks as m
assert e.REGISTRY["InvertedPendulum"] is m.InvertedPendulum
assert e.TASKS["InvertedPendulum"] is m.TASK
assert e.TASKS["InvertedPendulum"].grid == (1.0, 9.0, 17.0, 25.0, 33.0, 41.0, 49.0)
"""
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
