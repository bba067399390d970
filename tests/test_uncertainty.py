"""Uncertainty sets: sampling, lists, grids, JSON round trips, errors."""

import json

import numpy as np
import pytest

from robust_options import envs
from robust_options.envs import boxes, sets, specs, tasks


def test_paper_sets_hold_the_nominal_and_five_samples_in_range_reproducibly():
    cart = sets.paper_set("CartPole", seed=0)
    assert len(cart) == 6
    lengths = cart.values["length"]
    assert lengths[0] == 0.5  # the nominal model
    assert np.all((lengths >= 0.5) & (lengths <= 5.0))
    np.testing.assert_array_equal(lengths, sets.paper_set("CartPole", seed=0).values["length"])
    assert not np.array_equal(lengths, sets.paper_set("CartPole", seed=1).values["length"])
    sampled = sets.paper_set("CartPole", seed=0, include_nominal=False)
    np.testing.assert_array_equal(lengths[1:], sampled.values["length"])
    acro = sets.paper_set("Acrobot", seed=0)
    masses = acro.values["link_mass_1"]
    assert masses[0] == 1.0 and len(np.unique(masses)) == 6
    assert np.all((masses >= 1.0) & (masses <= 5.0))
    assert acro.params.link_mass_1.shape == (6,)
    assert acro.params.link_mass_2.shape == (6,)  # other fields broadcast along the model axis
    assert acro.params.torques.shape == (6, 2)


def test_truncated_normal_samples_follow_the_distribution():
    dist = tasks.TruncatedNormal(mean=1.0, std=0.5, low=0.0, high=10.0)
    s = sets.sample(envs.CartPoleParams(), {"length": dist}, 20_000, seed=3).values["length"]
    assert s.min() > 0.0 and s.max() <= 10.0
    # Truncation at 2 std below the mean shifts the mean up by std * phi(2) / (1 - Phi(2)).
    expected_mean = 1.0 + 0.5 * 0.05399 / 0.97725
    assert abs(s.mean() - expected_mean) < 0.02


def test_sample_over_several_fields_draws_each_independently():
    dists = {
        "length": tasks.Uniform(0.5, 5.0),
        "masspole": tasks.Uniform(0.05, 0.5),
    }
    u = sets.sample(envs.CartPoleParams(), dists, 1000, seed=0)
    assert abs(np.corrcoef(u.values["length"], u.values["masspole"])[0, 1]) < 0.1
    assert u.params.length.shape == u.params.masspole.shape == (1000,)


def test_from_values_and_grid():
    u = sets.from_values(envs.CartPoleParams(), length=[0.5, 1.0], masspole=[0.1, 0.3])
    assert len(u) == 2 and float(u.model(1).masspole) == pytest.approx(0.3)
    g = sets.grid(envs.AcrobotParams(), link_mass_1=[1.0, 2.0, 3.0], link_mass_2=[1.0, 2.0])
    assert len(g) == 6
    pairs = set(zip(g.values["link_mass_1"], g.values["link_mass_2"], strict=True))
    assert pairs == {(a, b) for a in (1.0, 2.0, 3.0) for b in (1.0, 2.0)}


def test_json_round_trip_is_exact_and_never_overwrites(tmp_path):
    u = sets.paper_set("Acrobot", seed=7)
    path = tmp_path / "set.json"
    u.save(path)
    loaded = sets.load(path)
    np.testing.assert_array_equal(loaded.values["link_mass_1"], u.values["link_mass_1"])
    np.testing.assert_array_equal(loaded.params.link_mass_1, u.params.link_mass_1)
    assert loaded.nominal == u.nominal
    assert json.loads(path.read_text())["provenance"]["seed"] == 7
    with pytest.raises(FileExistsError):
        u.save(path)


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: sets.from_values(envs.CartPoleParams(), length=[]), "at least one model"),
        (lambda: sets.grid(envs.CartPoleParams(), length=[]), "empty"),
        (lambda: sets.from_values(envs.CartPoleParams()), "at least one varied field"),
        (lambda: sets.from_values(envs.CartPoleParams(), lenght=[1.0]), "'lenght'"),
        (
            lambda: sets.from_values(envs.CartPoleParams(), kinematics_integrator=["euler"]),
            "'kinematics_integrator'",
        ),
        (
            lambda: sets.from_values(envs.CartPoleParams(), length=[1.0, -2.0]),
            r"length must be > 0 and finite, got \[-2.0\]",
        ),
        (
            lambda: sets.from_values(envs.CartPoleParams(), length=[1.0], masspole=[1, 2]),
            "one value per model",
        ),
        (lambda: sets.paper_set("Pong"), "'Pong'"),
        (lambda: tasks.TruncatedNormal(1.0, 0.0, 0.0, 2.0), "std > 0"),
        (lambda: tasks.Uniform(2.0, 1.0), "low < high"),
        (lambda: sets.sample(envs.CartPoleParams(), {}, 5, seed=0), "at least one field"),
    ],
)
def test_bad_sets_fail_with_clear_messages(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_a_set_from_a_spec_is_the_product_grid_with_the_nominal_first():
    task, product = specs.from_spec("CartPole:length=1/2,masspole=0.1/0.3")
    assert task == "CartPole"
    assert product.values["length"].tolist() == [0.5, 1, 1, 2, 2]  # the nominal (0.5, 0.1) first
    np.testing.assert_allclose(product.values["masspole"], [0.1, 0.1, 0.3, 0.1, 0.3], rtol=1e-6)
    _, holds_nominal = specs.from_spec("Acrobot:link_mass_1=1:5.5:4")
    assert holds_nominal.values["link_mass_1"].tolist() == [1.0, 2.5, 4.0, 5.5]
    with pytest.raises(ValueError, match="no traced field 'mass'"):
        specs.from_spec("Acrobot:mass=1/2")


def test_a_bad_grid_spec_is_quoted_with_the_grammar():
    with pytest.raises(ValueError, match="cannot read the values '1~2'") as error:
        specs.parse_spec("CartPole:length=1~2,masspole=0.1/0.2")
    assert "'CartPole:length=1~2,masspole=0.1/0.2'" in str(error.value)
    assert specs.GRAMMAR in str(error.value)


def test_spaced_grids_are_rounded_to_the_grid_decimals():
    _, axes = specs.parse_spec("CartPole:length=0.1:0.7:7")
    assert axes["length"].tolist() == [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]  # not 0.30000000000000004
    assert np.array_equal(np.round(axes["length"], tasks.GRID_DECIMALS), axes["length"])


def test_sets_for_takes_each_tasks_spec_else_the_default_kind():
    tasks_ = ("CartPole", "Acrobot")
    box_spec = "CartPole:length=0.5~5,masspole=0.05~0.5"
    given = specs.sets_for(tasks_, (box_spec,), "sampled", num_models=3, seed=2, box_samples=1)
    held = boxes.held_points(specs.box_from_spec(box_spec)[1], samples=1, seed=2)
    assert given[0].to_dict() == held.to_dict() and len(given[0]) == 4 + 1 + 1
    assert given[1].to_dict() == sets.paper_set("Acrobot", 2, 3).to_dict()
    even = specs.sets_for(tasks_, ("Acrobot:link_mass_1=2/3",), "even", 4, seed=0, box_samples=0)
    assert even[0].to_dict() == sets.even_set("CartPole", 4).to_dict()
    assert even[1].values["link_mass_1"].tolist() == [1.0, 2.0, 3.0]  # the nominal first
    with pytest.raises(ValueError, match="one of \\['sampled', 'even'\\]"):
        specs.sets_for(tasks_, (), "uniform", 4, seed=0, box_samples=0)
