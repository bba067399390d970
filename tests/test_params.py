"""Params dataclasses: validation with clear errors, pytree behaviour, no stored derived values."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robust_options import envs


@pytest.mark.parametrize(
    ("cls", "field", "value"),
    [
        (envs.CartPoleParams, "length", 0.0),
        (envs.CartPoleParams, "length", -0.5),
        (envs.CartPoleParams, "masspole", 0.0),
        (envs.CartPoleParams, "masscart", -1.0),
        (envs.CartPoleParams, "tau", 0.0),
        (envs.CartPoleParams, "gravity", math.nan),
        (envs.CartPoleParams, "force_mag", math.inf),
        (envs.CartPoleParams, "max_steps_in_episode", 0),
        (envs.CartPoleParams, "max_steps_in_episode", 10.5),
        (envs.AcrobotParams, "link_mass_1", 0.0),
        (envs.AcrobotParams, "link_mass_2", -2.0),
        (envs.AcrobotParams, "link_length_1", 0.0),
        (envs.AcrobotParams, "dt", 0.0),
        (envs.AcrobotParams, "dt", math.nan),
        (envs.AcrobotParams, "link_moi", -1.0),
    ],
)
def test_non_physical_values_raise_naming_field_and_value(cls, field, value):
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{field} must be .*got {value}"):
        cls(**{field: value})
    with pytest.raises(ValueError, match=rf"{field}"):
        cls().replace(**{field: value})


def test_empty_or_non_finite_torques_raise():
    with pytest.raises(ValueError, match=r"torques must be a non-empty list, got \[\]"):
        envs.AcrobotParams(torques=[])
    with pytest.raises(ValueError, match="torques"):
        envs.AcrobotParams(torques=[1.0, math.nan])


def test_bad_static_choices_and_unknown_fields_raise():
    with pytest.raises(ValueError, match="kinematics_integrator.*'rk4'"):
        envs.CartPoleParams(kinematics_integrator="rk4")
    with pytest.raises(ValueError, match="dynamics.*'book'.*'nips'"):
        envs.AcrobotParams(dynamics="other")
    with pytest.raises(ValueError, match=r"no field\(s\) \['lenght'\]"):
        envs.CartPoleParams().replace(lenght=1.0)
    with pytest.raises(ValueError, match="must be numeric"):
        envs.CartPoleParams(length="long")


def test_batched_params_are_built_by_batched_checked_elementwise_not_by_the_constructor():
    batch = envs._params.batched(envs.CartPoleParams(), 3, length=np.array([0.5, 1.0, 2.0]))
    assert batch.length.shape == (3,)
    with pytest.raises(ValueError, match=r"length must be > 0 and finite, got \[-1.0\]"):
        envs._params.batched(envs.CartPoleParams(), 3, length=np.array([0.5, -1.0, 2.0]))
    with pytest.raises(ValueError, match=r"length must hold one model's value .*shape \(3,\)"):
        envs.CartPoleParams(length=np.array([0.5, 1.0, 2.0]))
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), envs.AcrobotParams(), envs.AcrobotParams())
    assert stacked.torques.shape == (2, 2)


def test_tree_maps_and_tracers_skip_validation():
    params = envs.CartPoleParams()
    zeros = jax.tree.map(lambda _: 0, params)  # an in_axes spec: must not be "validated"
    assert zeros.length == 0
    # Inside jit, replace() with a traced value must work (no host check possible there).
    out = jax.jit(lambda p, v: p.replace(length=v).length * 2)(params, 3.0)
    assert float(out) == 6.0


def test_values_are_arrays_of_one_dtype_so_jit_does_not_retrace():
    p = envs.CartPoleParams(length=2)  # an int given for a float field
    assert p.length.dtype == jnp.float32
    assert p.max_steps_in_episode.dtype == jnp.int32
    f = jax.jit(lambda p: p.length)
    f(envs.CartPoleParams(length=1))
    f(envs.CartPoleParams(length=1.5))
    f(envs.CartPoleParams(length=np.float64(2.5)))
    assert f._cache_size() == 1


def test_no_derived_quantities_are_stored():
    names = {f.name for f in dataclasses.fields(envs.CartPoleParams)}
    assert not names & {"total_mass", "polemass_length"}
    # And the physics sees a replaced field immediately (no stale cache).
    s = jnp.array([0.0, 0.0, 0.1, 0.0])
    short = envs.cartpole.transition(s, 1, envs.CartPoleParams(length=0.5))
    long = envs.cartpole.transition(s, 1, envs.CartPoleParams().replace(length=5.0))
    assert float(short[3]) / float(long[3]) == pytest.approx(10.0)  # theta_acc ~ 1/length


def test_to_dict_round_trips_and_equality_compares_values():
    p = envs.AcrobotParams(link_mass_1=2.5, torques=(-1.0, 0.0, 1.0), dynamics="nips")
    d = envs.to_dict(p)
    assert d["link_mass_1"] == 2.5 and d["torques"] == [-1.0, 0.0, 1.0]
    assert envs.from_dict(envs.AcrobotParams, d) == p
    assert p != p.replace(link_mass_1=2.0)
    assert p != p.replace(dynamics="book")
    assert "link_mass_1=2.5" in repr(p)
