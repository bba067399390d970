"""Box sets: validation that names the field, exact JSON round trips, the map between the
unit cube and the box's models that the searches rely on, and the points a deep agent
holds for a box."""

import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robust_options import envs
from robust_options.envs import boxes, sets, specs

CARTPOLE = envs.CartPoleParams()
THREE_D = {"length": (0.5, 5.0), "masspole": (0.05, 0.5), "force_mag": (5.0, 15.0)}


def three_d_box():
    return boxes.box(CARTPOLE, **THREE_D)


@pytest.mark.parametrize(
    ("bounds", "message"),
    [
        ({"lenght": (1.0, 2.0)}, "no traced field 'lenght'"),
        ({"length": (-1.0, 2.0)}, "CartPoleParams.length must be > 0"),
        ({"length": (0.0, 2.0)}, "CartPoleParams.length must be > 0"),
        ({"masspole": (0.1, 0.2), "gravity": (-1.0, 9.8)}, "CartPoleParams.gravity must be >= 0"),
        ({"length": (2.0, 1.0)}, "range of 'length' must be finite with low < high"),
        ({"length": (1.0, 1.0)}, "range of 'length' must be finite with low < high"),
        ({"length": (1.0, float("inf"))}, "range of 'length' must be finite"),
        ({"length": (float("nan"), 1.0)}, "range of 'length' must be finite"),
        ({"max_steps_in_episode": (100.0, 200.0)}, "max_steps_in_episode is not a real scalar"),
        ({"kinematics_integrator": (0.0, 1.0)}, "no traced field 'kinematics_integrator'"),
        ({"length": (1.0, 2.0, 3.0)}, "range of 'length' must be \\(low, high\\)"),
        ({}, "at least one varied field"),
    ],
)
def test_bad_boxes_raise_naming_the_field(bounds, message):
    with pytest.raises(ValueError, match=message):
        boxes.box(CARTPOLE, **bounds)


def test_a_vector_field_is_refused_by_name():
    with pytest.raises(ValueError, match="AcrobotParams.torques is not a real scalar"):
        boxes.box(envs.AcrobotParams(), torques=(-1.0, 1.0))


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("Pong:length=1~2", "TASK one of"),
        ("CartPole", "TASK one of"),
        ("CartPole:length=1~2~3", "must look like 'field=lo~hi'"),
        ("CartPole:length", "must look like 'field=lo~hi'"),
        ("CartPole:length=1:2", "must look like 'field=lo~hi'"),  # lo:hi:n's grid, not a box
        ("CartPole:length=a~2", "cannot read the range 'a~2' of 'length'"),
        ("CartPole:length=1~2,length=2~3", "'length' appears twice"),
        ("CartPole:length=3~2", "low < high"),
        ("CartPole:masscart=0~2", "masscart must be > 0"),
    ],
)
def test_bad_specs_raise(spec, message):
    with pytest.raises(ValueError, match=message):
        specs.box_from_spec(spec)


def test_a_bad_spec_is_quoted_with_the_grammar():
    with pytest.raises(ValueError) as error:
        specs.box_from_spec("CartPole:length=1~2~3")
    assert "'CartPole:length=1~2~3'" in str(error.value) and specs.GRAMMAR in str(error.value)


def test_spec_gives_the_box_of_its_bounds_in_order():
    task, b = specs.box_from_spec("Acrobot:link_mass_2=0.5~2,link_mass_1=1~5")
    assert task == "Acrobot" and b.fields == ("link_mass_2", "link_mass_1")
    np.testing.assert_array_equal(b.lows, [0.5, 1.0])
    np.testing.assert_array_equal(b.highs, [2.0, 5.0])
    assert b.nominal == envs.AcrobotParams()
    paper = boxes.paper_box("CartPole")
    assert paper.bounds == {"length": envs.TASKS["CartPole"].range}


def test_attack_reads_lo_tilde_hi_and_the_old_lo_colon_hi_with_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new syntax warns of nothing
        task, new = specs.attack_box("CartPole:length=0.5~5,masspole=0.05~0.5")
    with pytest.warns(FutureWarning, match="'CartPole:length=0.5~5,masspole=0.05~0.5'"):
        assert specs.attack_box("CartPole:length=0.5:5,masspole=0.05~0.5") == (task, new)
    with pytest.raises(ValueError, match="must look like 'field=lo~hi'"):
        specs.attack_box("CartPole:length=1:2:3")  # a grid is not a box


def test_json_round_trip_is_exact_and_load_reads_either_kind(tmp_path):
    nominal = CARTPOLE.replace(gravity=9.81, max_steps_in_episode=500)
    bounds = {"length": (0.1 + 0.2, 1 / 3), "masspole": (1e-7, 0.7), "tau": (0.01, 0.0200001)}
    b = boxes.box(nominal, **bounds)
    b.save(tmp_path / "box.json")
    back = sets.load(tmp_path / "box.json")
    assert isinstance(back, boxes.Box) and back == b and back.fields == b.fields
    assert back.bounds == b.bounds  # bit-exact floats, not approximately
    assert back.nominal == nominal and back.provenance == b.provenance
    assert json.loads((tmp_path / "box.json").read_text())["kind"] == "box"
    with pytest.raises(FileExistsError):
        b.save(tmp_path / "box.json")
    finite = sets.grid(nominal, length=[0.5, 1.0])
    finite.save(tmp_path / "set.json")
    assert isinstance(sets.load(tmp_path / "set.json"), sets.UncertaintySet)
    assert sets.from_dict(b.to_dict()) != boxes.box(CARTPOLE, **bounds)  # nominal


def test_unit_coordinates_map_onto_the_box_and_clip_outside_points_to_its_faces():
    b = three_d_box()
    u = np.array([[0.0, 0.5, 1.0], [0.25, 0.75, 0.1]])
    np.testing.assert_allclose(b.to_unit(b.from_unit(u)), u, atol=1e-6)
    np.testing.assert_allclose(b.from_unit(u)[0], [0.5, 0.275, 15.0], rtol=1e-6)
    np.testing.assert_allclose(
        b.from_unit(np.array([[-3.0, 0.5, 7.0]])), b.from_unit(np.array([[0.0, 0.5, 1.0]]))
    )
    # On the host, in float64: the box's ends are exactly 0 and 1.
    ends = b.to_unit(np.stack([b.lows, b.highs]))
    assert ends.dtype == np.float64 and ends.tolist() == [[0.0] * 3, [1.0] * 3]


def test_values_at_unit_are_the_values_of_the_models_built_from_them():
    b = boxes.box(CARTPOLE, length=(0.1, 1 / 3), masspole=(0.05, 0.5))
    u = np.array([[0.3, 0.7], [1 / 3, 2.0], [-1.0, 0.1]])
    values = b.values_at_unit(u)
    exact = b.lows + np.clip(u, 0.0, 1.0) * (b.highs - b.lows)  # float64, unrounded
    assert values.dtype == np.float64 and not np.array_equal(values, exact)
    np.testing.assert_array_equal(values, exact.astype(np.float32))
    params = b.params_at(values)
    np.testing.assert_array_equal(np.asarray(params.length, np.float64), values[:, 0])
    np.testing.assert_array_equal(params.masspole, b.at_unit(np.clip(u, 0, 1)).masspole)


def test_at_unit_builds_one_model_or_a_batch_and_differentiates_under_jit_and_vmap():
    b = three_d_box()
    one = b.at_unit(np.array([0.0, 0.5, 1.0]))
    assert np.shape(one.length) == () and np.shape(one.gravity) == ()
    assert one == CARTPOLE.replace(length=0.5, masspole=0.275, force_mag=15.0)
    batch = jax.jit(jax.vmap(b.at_unit))(jnp.full((5, 3), 0.5))
    assert batch.length.shape == (5,) and batch.gravity.shape == (5,)
    np.testing.assert_array_equal(batch.gravity, np.full(5, np.float32(9.8)))
    # d length / d u_0 is the width of the box's length range; masspole does not depend on it.
    grad = jax.jit(jax.grad(lambda u: b.at_unit(u).length + 0 * b.at_unit(u).masspole))
    np.testing.assert_allclose(grad(jnp.array([0.3, 0.3, 0.3])), [4.5, 0.0, 0.0], rtol=1e-6)


def test_params_at_steps_like_replaced_nominals():
    b = three_d_box()
    env = envs.make("CartPole")
    values = np.array([[0.5, 0.05, 5.0], [2.3, 0.31, 12.0], [5.0, 0.5, 15.0]])
    params = b.params_at(values)
    s = envs.EnvState(jnp.array([0.1, -0.2, 0.05, 0.3]), jnp.int32(0))
    step = jax.vmap(lambda p: env.step_env(s, 1, p)[1].physics)
    got = np.asarray(jax.jit(step)(params))
    for i, row in enumerate(values):
        one = CARTPOLE.replace(**dict(zip(b.fields, row.tolist(), strict=True)))
        np.testing.assert_allclose(got[i], env.step_env(s, 1, one)[1].physics, rtol=1e-6)


def test_held_points_are_the_vertices_centre_and_samples_and_remember_their_box():
    b = three_d_box()
    held = boxes.held_points(b, samples=4, seed=3)
    assert len(held) == 8 + 1 + 4
    points = np.stack([held.values[f] for f in b.fields], axis=1)
    np.testing.assert_allclose(b.to_unit(points[:8]) % 1, 0.0)  # the 8 vertices, exactly
    np.testing.assert_allclose(points[8], (b.lows + b.highs) / 2)
    assert held.provenance["box"] == {n: list(r) for n, r in b.bounds.items()}
    assert boxes.box_of(held) == b and boxes.box_of(sets.grid(CARTPOLE, length=[1.0])) is None
    again = boxes.held_points(b, samples=4, seed=3)
    assert all(np.array_equal(held.values[f], again.values[f]) for f in b.fields)
