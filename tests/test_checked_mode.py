"""Checked mode (checkify assertions on actions, traced params, observations) and the
one-model rule of params construction (batches go through uncertainty sets)."""

import doctest

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental import checkify

from robust_options import envs
from robust_options.envs import _params, checked_mode
from robust_options.envs import sets as model_sets
from robust_options.envs.checked_mode import CheckedEnvironment, checked

ENV_NAMES = ["CartPole", "Acrobot"]


def test_the_module_docstring_example_runs():
    result = doctest.testmod(checked_mode, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def checked_step_error(env, action, params, state=None):
    """The checkify error of one jitted checked step (None when every check passed)."""
    env = checked(env)
    if state is None:
        _obs, state = env.reset(jax.random.key(0), env.default_params)
    err, _out = checkify.checkify(jax.jit(env.step))(jax.random.key(1), state, action, params)
    return err.get()


@pytest.mark.parametrize(
    ("name", "action"), [("CartPole", 5), ("CartPole", -1), ("Acrobot", 3), ("Acrobot", -1)]
)
def test_out_of_range_actions_are_reported_naming_the_action(name, action):
    env = envs.make(name)
    n = env.num_actions(env.default_params)
    message = checked_step_error(env, action, env.default_params)
    assert message is not None
    assert f"{name} action must be an integer index in range({n}), got {action}" in message
    assert checked_step_error(env, n - 1, env.default_params) is None  # the last valid index


# The plain environments' behaviour on bad inputs, as checked_mode's docstring documents it
# (the hazard checked mode exists for). These tests state that documentation, not a
# requirement: a fix that makes the plain environments safe (refusing or clamping a bad
# action, or validating traced params) may change what they pin; change the docstring and
# these tests with it.
DOC = " ".join(checked_mode.__doc__.split())


def test_the_plain_envs_take_a_bad_action_as_the_docstring_says():
    """CartPole pushes left for anything but 1 (so 5, -1 and 0.7 act as 0); Acrobot's
    ``torques[a]`` clamps an index past the end and counts a negative one from the end."""
    assert "``0.7`` all push left" in DOC and "clamps an index past the end" in DOC
    env = envs.make("CartPole")
    s = jnp.array([0.0, 0.0, 0.05, 0.0])
    left = env.transition(s, 0, env.default_params)
    for action in (5, -1, 0.7):
        np.testing.assert_array_equal(env.transition(s, action, env.default_params), left)
    acrobot = envs.make("Acrobot")  # torques [-1, +1]: 3 acts as 1, -1 as 1 too
    last = acrobot.transition(jnp.zeros(4), 1, acrobot.default_params)
    for action in (3, -1):
        np.testing.assert_array_equal(
            acrobot.transition(jnp.zeros(4), action, acrobot.default_params), last
        )


def test_a_plain_env_takes_a_traced_zero_length_as_the_docstring_says():
    """Under jit, length=0 gives non-finite observations and done=False."""
    assert "``length=0.0`` passed under ``jit`` divides by zero" in DOC
    env = envs.make("CartPole")
    _obs, state = env.reset(jax.random.key(0))
    step = jax.jit(
        lambda v: env.step(jax.random.key(1), state, 1, env.default_params.replace(length=v))
    )
    obs, _state, _reward, done, _info = step(0.0)
    assert not np.isfinite(np.asarray(obs)).all() and not bool(done)


def test_a_fractional_cartpole_action_is_reported():
    message = checked_step_error(envs.make("CartPole"), 0.7, envs.CartPoleParams())
    assert "CartPole action must be an integer index in range(2), got 0.69999" in message


def test_a_float_acrobot_action_cannot_reach_the_physics():
    """Acrobot indexes its torque table: a float action fails at trace time, checked or not."""
    for env in (envs.make("Acrobot"), checked(envs.make("Acrobot"))):
        with pytest.raises(TypeError, match="ndexer must have integer"):
            checkify.checkify(jax.jit(env.transition))(jnp.zeros(4), 0.7, env.default_params)


@pytest.mark.parametrize(
    ("name", "field", "value"),
    [
        ("CartPole", "length", 0.0),
        ("CartPole", "masspole", -1.0),
        ("CartPole", "tau", jnp.nan),
        ("CartPole", "gravity", -9.8),  # nonnegative
        ("CartPole", "force_mag", jnp.inf),  # finite
        ("CartPole", "max_steps_in_episode", 0),  # an int field
        ("Acrobot", "link_mass_1", -1.0),
        ("Acrobot", "dt", 0.0),
        ("Acrobot", "torques", jnp.array([-1.0, jnp.nan])),  # a vector field
    ],
)
def test_non_physical_traced_params_are_reported_naming_the_field(name, field, value):
    env = envs.make(name)
    cls = type(env.default_params).__name__
    requirement = _params.requirement(env.params_type.__dataclass_fields__[field])
    # Built inside jit from a traced value: the host check never sees it.
    bad = jax.jit(lambda v: env.default_params.replace(**{field: v}))(value)
    message = checked_step_error(env, 1, bad)
    assert message is not None and f"{cls}.{field} must be {requirement}, got" in message
    # Every reset checks them too (reset is where an episode first reads its params).
    err, _ = checkify.checkify(jax.jit(checked(env).reset))(jax.random.key(0), bad)
    assert f"{cls}.{field} must be" in err.get()


def test_a_traced_zero_length_is_reported_by_the_checked_mode():
    env = envs.make("CartPole")
    message = checked_step_error(
        env, 1, jax.jit(lambda v: env.default_params.replace(length=v))(0.0)
    )
    assert "CartPoleParams.length must be > 0 and finite, got 0.0" in message


def test_non_finite_observations_are_reported_unless_disabled():
    env = envs.make("CartPole")
    state = envs.EnvState(physics=jnp.array([0.0, jnp.inf, 0.0, 0.0]), time=jnp.int32(0))
    obs_of = lambda e: checkify.checkify(jax.jit(e.step_env))(state, 1, e.default_params)
    err, _ = obs_of(checked(env))
    assert "CartPole observation is not finite" in err.get()
    err, _ = obs_of(checked(env, finite_observations=False))
    assert err.get() is None


@pytest.mark.parametrize("name", ENV_NAMES)
def test_a_valid_checked_step_is_bit_identical_to_the_plain_step(name):
    env, safe = envs.make(name), checked(envs.make(name))
    n = 64
    batch = model_sets.paper_set(name, seed=0).params
    models = jax.tree.map(lambda x: jnp.resize(x, (n, *x.shape[1:])), batch)
    keys = jax.random.split(jax.random.key(3), n)
    _obs, state = jax.vmap(env.reset)(keys, models)
    state = state.replace(physics=state.physics * 30.0)  # far from the reset box: many ends
    state = state.replace(time=jnp.arange(n, dtype=jnp.int32) * 9)  # some truncations
    actions = jnp.arange(n) % env.num_actions(env.default_params)
    plain = jax.jit(jax.vmap(env.step))(keys, state, actions, models)
    err, out = checkify.checkify(jax.jit(jax.vmap(safe.step)))(keys, state, actions, models)
    assert err.get() is None
    assert jax.tree.structure(out) == jax.tree.structure(plain)
    for got, want in zip(jax.tree.leaves(out), jax.tree.leaves(plain), strict=True):
        np.testing.assert_array_equal(got, want)
    assert bool(plain[3].any()) and not bool(plain[3].all())  # both branches of the reset
    # Eagerly (no jit), a valid checked step equals the plain one too.
    one = jax.tree.map(lambda x: x[0], (state, models))
    for got, want in zip(
        jax.tree.leaves(safe.step(keys[0], one[0], 1, one[1])),
        jax.tree.leaves(env.step(keys[0], one[0], 1, one[1])),
        strict=True,
    ):
        np.testing.assert_array_equal(got, want)


def test_checks_under_vmap_name_the_bad_model():
    env = checked(envs.make("CartPole"))
    lengths = jnp.array([0.5, 1.0, 0.0, 2.0])
    models = jax.vmap(lambda v: env.default_params.replace(length=v))(lengths)  # traced
    keys = jax.random.split(jax.random.key(0), 4)
    _obs, state = jax.vmap(envs.make("CartPole").reset)(keys, models)
    actions = jnp.ones(4, jnp.int32)
    # checkify outside vmap: one error for the batch; inside: one per model, located.
    err, _ = checkify.checkify(jax.jit(jax.vmap(env.step)))(keys, state, actions, models)
    assert "CartPoleParams.length must be > 0 and finite, got 0.0" in err.get()
    err, _ = jax.jit(jax.vmap(checkify.checkify(env.step)))(keys, state, actions, models)
    assert "at mapped index 2: CartPoleParams.length must be > 0" in err.get()


def test_checks_are_loud_eagerly_and_never_dropped_under_jit():
    env = checked(envs.make("CartPole"))
    _obs, state = env.reset(jax.random.key(0))
    with pytest.raises(checkify.JaxRuntimeError, match="action must be an integer index"):
        env.step(jax.random.key(1), state, 5)
    with pytest.raises(ValueError, match="not functionalized"):
        jax.jit(env.step)(jax.random.key(1), state, 1)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_checked_env_is_a_drop_in_for_the_agents(name):
    """The robust target (what the deep and linear agents call) runs on a checked env."""
    from robust_options.robust import robust_target

    env, safe = envs.make(name), checked(envs.make(name))
    assert isinstance(safe, CheckedEnvironment) and isinstance(safe, envs.Environment)
    assert safe.name == env.name and safe.params_type is env.params_type
    assert safe.observation_size == env.observation_size
    assert safe.num_actions(env.default_params) == env.num_actions(env.default_params)
    assert safe.default_params == env.default_params
    assert checked(safe).env is safe.env  # never nested
    models = model_sets.paper_set(name, seed=0).params
    s = jnp.array([0.1, -0.2, 0.05, 0.3])

    def target(e, a):
        return robust_target(e, s, a, models, lambda s, p: jnp.sin(s).sum(), 0.9)

    err, got = checkify.checkify(jax.jit(target, static_argnums=0))(safe, 1)
    assert err.get() is None and float(got) == float(jax.jit(target, static_argnums=0)(env, 1))
    err, _ = checkify.checkify(jax.jit(target, static_argnums=0))(safe, 7)
    assert f"{name} action must be an integer index" in err.get()


@pytest.mark.parametrize(
    "build",
    [
        lambda: envs.CartPoleParams().replace(length=[1.0, 2.0]),
        lambda: envs.CartPoleParams(length=[1.0, 2.0]),
        lambda: envs.CartPoleParams(length=np.array([[1.0]])),
    ],
)
def test_a_batch_given_to_one_model_is_refused_naming_field_and_shape(build):
    with pytest.raises(
        ValueError, match=r"CartPoleParams\.length must hold one model's value"
    ) as e:
        build()
    assert "got shape (" in str(e.value) and "go through robust_options.envs.sets" in str(e.value)


def test_vector_fields_hold_one_list_per_model():
    assert envs.AcrobotParams(torques=[-2.0, 0.0, 2.0]).torques.shape == (3,)
    with pytest.raises(ValueError, match=r"torques must hold one model's value .*shape \(2, 2\)"):
        envs.AcrobotParams(torques=[[-1.0, 1.0], [-2.0, 2.0]])


def test_batched_builds_what_stacking_models_builds_and_checks_elementwise():
    nominal = envs.AcrobotParams(max_steps_in_episode=30)
    torques = np.array([[-1.0, 1.0], [-2.0, 2.0], [-3.0, 3.0]])
    batch = _params.batched(nominal, 3, link_mass_1=[1.0, 2.0, 3.0], torques=torques)
    models = [
        nominal.replace(link_mass_1=m, torques=t)
        for m, t in zip([1.0, 2.0, 3.0], torques, strict=True)
    ]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *models)
    assert jax.tree.structure(batch) == jax.tree.structure(stacked)
    for got, want in zip(jax.tree.leaves(batch), jax.tree.leaves(stacked), strict=True):
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
    # A set over the vector field builds the same batch (2-d torques).
    model_set = model_sets.from_values(nominal, link_mass_1=[1.0, 2.0, 3.0], torques=torques)
    np.testing.assert_array_equal(model_set.params.torques, torques)
    bad = [
        (dict(link_mass_1=[1.0, -2.0, 3.0]), r"link_mass_1 must be > 0 and finite, got \[-2.0\]"),
        (dict(link_mass_1=[1.0, 2.0]), r"link_mass_1 must hold 3 values .*shape \(2,\)"),
        (dict(link_mass_1=1.0), r"link_mass_1 must hold one value per model"),
        (dict(torques=[-1.0, 0.0, 1.0]), r"torques must hold one value per model \(2-d\)"),
        (dict(dynamics=["nips"] * 3), r"no traced field\(s\) \['dynamics'\]"),
    ]
    for values, message in bad:
        with pytest.raises(ValueError, match=message):
            _params.batched(nominal, 3, **values)


def test_replace_on_a_batch_checks_only_the_changed_fields():
    batch = model_sets.grid(envs.CartPoleParams(), length=[0.5, 1.0]).params
    shorter = batch.replace(tau=0.01)  # the batched length is not re-checked as one model
    np.testing.assert_array_equal(shorter.length, batch.length)
    assert float(shorter.tau) == pytest.approx(0.01)
    with pytest.raises(ValueError, match="tau must be > 0"):
        batch.replace(tau=0.0)
