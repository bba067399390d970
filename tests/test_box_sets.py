"""Box sets: validation that names the field, exact JSON round trips, and the maps the
searches rely on (unit cube, projection, sampling, vertices) against brute force."""

import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robust_options import envs
from robust_options.envs import uncertainty

CARTPOLE = envs.CartPoleParams()
THREE_D = {"length": (0.5, 5.0), "masspole": (0.05, 0.5), "force_mag": (5.0, 15.0)}


def three_d_box():
    return uncertainty.box(CARTPOLE, **THREE_D)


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
        uncertainty.box(CARTPOLE, **bounds)


def test_a_vector_field_is_refused_by_name():
    with pytest.raises(ValueError, match="AcrobotParams.torques is not a real scalar"):
        uncertainty.box(envs.AcrobotParams(), torques=(-1.0, 1.0))


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("Pendulum:length=1:2", "TASK one of"),
        ("CartPole", "TASK one of"),
        ("CartPole:length=1:2:3", "must look like 'field=lo:hi'"),
        ("CartPole:length", "must look like 'field=lo:hi'"),
        ("CartPole:length=a:2", "cannot read the range 'a:2' of 'length'"),
        ("CartPole:length=1:2,length=2:3", "'length' appears twice"),
        ("CartPole:length=3:2", "low < high"),
        ("CartPole:masscart=0:2", "masscart must be > 0"),
    ],
)
def test_bad_specs_raise(spec, message):
    with pytest.raises(ValueError, match=message):
        uncertainty.box_from_spec(spec)


def test_spec_gives_the_box_of_its_bounds_in_order():
    task, b = uncertainty.box_from_spec("Acrobot:link_mass_2=0.5:2,link_mass_1=1:5")
    assert task == "Acrobot" and b.fields == ("link_mass_2", "link_mass_1")
    assert uncertainty.box_from_spec("Acrobot:link_mass_2=0.5~2,link_mass_1=1~5")[1] == b
    np.testing.assert_array_equal(b.lows, [0.5, 1.0])
    np.testing.assert_array_equal(b.highs, [2.0, 5.0])
    assert b.nominal == envs.AcrobotParams()
    paper = uncertainty.paper_box("CartPole")
    assert paper.bounds == {"length": envs.TASKS["CartPole"].range}


def test_json_round_trip_is_exact_and_load_reads_either_kind(tmp_path):
    nominal = CARTPOLE.replace(gravity=9.81, max_steps_in_episode=500)
    bounds = {"length": (0.1 + 0.2, 1 / 3), "masspole": (1e-7, 0.7), "tau": (0.01, 0.0200001)}
    b = uncertainty.box(nominal, **bounds)
    b.save(tmp_path / "box.json")
    back = uncertainty.load(tmp_path / "box.json")
    assert isinstance(back, uncertainty.Box) and back == b and back.fields == b.fields
    assert back.bounds == b.bounds  # bit-exact floats, not approximately
    assert back.nominal == nominal and back.provenance == b.provenance
    assert json.loads((tmp_path / "box.json").read_text())["kind"] == "box"
    with pytest.raises(FileExistsError):
        b.save(tmp_path / "box.json")
    finite = uncertainty.grid(nominal, length=[0.5, 1.0])
    finite.save(tmp_path / "set.json")
    assert isinstance(uncertainty.load(tmp_path / "set.json"), uncertainty.UncertaintySet)
    assert uncertainty.from_dict(b.to_dict()) != uncertainty.box(CARTPOLE, **bounds)  # nominal


def test_sample_is_uniform_in_the_box_and_reproducible():
    b = three_d_box()
    draw = jax.jit(b.sample, static_argnums=1)
    params = draw(jax.random.key(0), 4000)
    v = np.asarray(b.values_of(params))
    assert v.shape == (4000, 3) and bool(b.contains(params).all())
    u = (v - b.lows) / (b.highs - b.lows)
    # Uniform on [0, 1]: mean 1/2 and variance 1/12 per axis (4000 draws: +-0.015, +-0.004).
    np.testing.assert_allclose(u.mean(axis=0), 0.5, atol=0.02)
    np.testing.assert_allclose(u.var(axis=0), 1 / 12, atol=0.006)
    assert abs(np.corrcoef(u.T)[0, 1]) < 0.05  # independent axes
    np.testing.assert_allclose(v, b.values_of(b.sample(jax.random.key(0), 4000)), rtol=1e-6)
    assert not np.array_equal(v, b.values_of(draw(jax.random.key(1), 4000)))
    # The other fields are the nominal's, broadcast over the models.
    np.testing.assert_array_equal(params.gravity, np.full(4000, np.float32(9.8)))


def test_box_params_step_like_replaced_nominals():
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


def test_unit_coordinates_map_onto_the_box_and_clip_outside_points_to_its_faces():
    b = three_d_box()
    u = np.array([[0.0, 0.5, 1.0], [0.25, 0.75, 0.1]])
    np.testing.assert_allclose(b.to_unit(b.from_unit(u)), u, atol=1e-6)
    np.testing.assert_allclose(b.from_unit(u)[0], [0.5, 0.275, 15.0], rtol=1e-6)
    np.testing.assert_allclose(
        b.from_unit(np.array([[-3.0, 0.5, 7.0]])), b.from_unit(np.array([[0.0, 0.5, 1.0]]))
    )


def test_project_is_the_nearest_point_of_the_box():
    b = three_d_box()
    key = jax.random.key(3)
    scale = b.highs - b.lows
    outside = b.lows - scale + 3 * scale * np.asarray(jax.random.uniform(key, (50, 3)))
    projected = jax.jit(b.project)(b.params_at(outside))
    p = np.asarray(b.values_of(projected))
    assert bool(b.contains(projected).all())
    # Brute force: no point of a dense sample of the box (its vertices included) is nearer.
    dense = np.asarray(b.values_of(b.sample(jax.random.key(4), 20000)))
    dense = np.concatenate([dense, np.asarray(b.values_of(b.vertices().params))])
    for x, px in zip(outside, p, strict=True):
        nearest = np.min(np.linalg.norm(dense - x, axis=1))
        assert np.linalg.norm(px - x) <= nearest + 1e-5
    inside = b.sample(jax.random.key(5), 10)
    np.testing.assert_array_equal(b.values_of(b.project(inside)), b.values_of(inside))
    single = b.project(CARTPOLE.replace(length=9.0, force_mag=1.0))
    assert float(single.length) == 5.0 and float(single.force_mag) == 5.0
    assert float(single.masspole) == pytest.approx(0.1)  # inside: unchanged


def test_vertices_and_grid_are_the_corners_and_the_product_grid():
    b = three_d_box()
    corners = b.vertices()
    assert len(corners) == 8
    got = {tuple(np.round(row, 6)) for row in np.stack([corners.values[f] for f in b.fields], 1)}
    assert got == set(itertools.product(*(np.round(x, 6) for x in b.bounds.values())))
    g = b.grid(4)
    assert len(g) == 4**3
    np.testing.assert_allclose(sorted(set(g.values["masspole"])), np.linspace(0.05, 0.5, 4))
    with pytest.raises(ValueError, match=">= 2 points per axis"):
        b.grid(1)
