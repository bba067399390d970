"""The worst-case operator sigma against brute-force stepping of each model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robust_options import envs, robust
from robust_options.envs import sets
from robust_options.robust import per_model_backups, robust_target

GAMMA = 0.9


def value(s_next, params):
    """An arbitrary nonlinear bootstrap value, so that the min is not trivially the same."""
    del params
    return jnp.sin(3 * s_next).sum() + s_next[0] ** 2


def brute_force(env, s, a, model_set, reduce):
    backups = []
    for i in range(len(model_set)):
        p = model_set.model(i)
        s_next = env.transition(s, a, p)
        terminated = bool(env.is_terminal(s_next, p))
        r = float(env.reward(s_next, terminated, p))
        backups.append(r + GAMMA * (0.0 if terminated else float(value(s_next, p))))
    return min(backups) if reduce == "min" else float(np.mean(backups))


@pytest.mark.parametrize("name", ["CartPole", "Acrobot"])
@pytest.mark.parametrize("reduce", ["min", "mean"])
def test_robust_target_equals_brute_force_over_models(name, reduce):
    env = envs.make(name)
    model_set = sets.paper_set(name, seed=0)
    target = jax.jit(
        lambda s, a: robust_target(env, s, a, model_set.params, value, GAMMA, reduce=reduce)
    )
    rng = np.random.default_rng(0)
    for _ in range(20):
        s = jnp.asarray(rng.uniform(-0.3, 0.3, 4), jnp.float32)
        a = int(rng.integers(env.num_actions(env.default_params)))
        expected = brute_force(env, s, a, model_set, reduce)
        assert float(target(s, a)) == pytest.approx(expected, rel=1e-5, abs=1e-5)


def test_terminated_models_do_not_bootstrap():
    env = envs.make("CartPole")
    # With semi-implicit Euler the next angle depends on the pole length: pushing left
    # here drops the short pole past 12 degrees while the long one stays up.
    nominal = env.default_params.replace(kinematics_integrator="semi-implicit")
    s = jnp.array([0.0, 0.0, 0.2, 0.2])
    models = sets.from_values(nominal, length=[0.5, 5.0]).params
    backups = per_model_backups(env, s, 0, models, lambda s, p: jnp.float32(100.0), GAMMA)
    np.testing.assert_allclose(backups, [1.0, 1.0 + GAMMA * 100.0])


def test_observed_reward_and_termination_override_each_models_own():
    env = envs.make("CartPole")
    s = jnp.array([0.0, 0.0, 0.2, 2.0])
    models = sets.from_values(env.default_params, length=[0.5, 5.0]).params
    observed = (jnp.float32(1.0), jnp.bool_(False))
    backups = per_model_backups(env, s, 1, models, lambda s, p: jnp.float32(100.0), GAMMA, observed)
    np.testing.assert_allclose(backups, [1.0 + GAMMA * 100.0] * 2)


def test_one_model_set_reduces_to_the_nominal_backup():
    env = envs.make("Acrobot")
    nominal = sets.from_values(env.default_params, link_mass_1=[1.0])
    s = jnp.array([0.3, -0.2, 1.0, -2.0])
    s_next = env.transition(s, 0, env.default_params)
    expected = -1.0 + GAMMA * value(s_next, None)
    got = robust_target(env, s, 0, nominal.params, value, GAMMA)
    assert float(got) == pytest.approx(float(expected), rel=1e-6)


# ---- the softer reductions ------------------------------------------------------------------
BACKUPS = np.random.default_rng(3).normal(size=(7, 6)).astype(np.float32)  # 7 states, 6 models


def test_cvar_at_one_over_k_is_the_min_and_at_one_the_mean():
    k = BACKUPS.shape[-1]
    np.testing.assert_array_equal(robust.cvar(BACKUPS, 1.0 / k), BACKUPS.min(axis=-1))
    np.testing.assert_allclose(robust.cvar(BACKUPS, 1.0), BACKUPS.mean(axis=-1), rtol=1e-6)


@pytest.mark.parametrize("alpha", [0.2, 0.34, 0.5, 0.51, 0.99])
def test_cvar_is_the_mean_of_the_worst_ceil_alpha_k_by_brute_force(alpha):
    k = BACKUPS.shape[-1]
    n = int(np.ceil(alpha * k))
    expected = [np.mean(sorted(row)[:n]) for row in BACKUPS]
    got = jax.jit(robust.cvar)(BACKUPS, jnp.float32(alpha))  # traced strength
    np.testing.assert_allclose(got, expected, rtol=1e-6)


def test_contamination_at_zero_is_the_nominal_and_at_one_the_min():
    nominal = BACKUPS[:, 0] + 1.0
    np.testing.assert_array_equal(robust.contaminated(nominal, BACKUPS, 0.0), nominal)
    np.testing.assert_array_equal(robust.contaminated(nominal, BACKUPS, 1.0), BACKUPS.min(-1))
    eps = 0.3
    expected = [(1 - eps) * y + eps * min(row) for y, row in zip(nominal, BACKUPS, strict=True)]
    np.testing.assert_allclose(robust.contaminated(nominal, BACKUPS, eps), expected, rtol=1e-6)


def test_the_double_estimator_values_the_model_its_chooser_finds_worst():
    np.testing.assert_array_equal(robust.chosen_by(BACKUPS, BACKUPS), BACKUPS.min(axis=-1))
    chooser = -BACKUPS  # picks the best model instead: its own values are read
    np.testing.assert_array_equal(robust.chosen_by(chooser, BACKUPS), BACKUPS.max(axis=-1))
    other = BACKUPS[:, ::-1] * 2.0
    expected = [other[i, np.argmin(BACKUPS[i])] for i in range(len(BACKUPS))]
    np.testing.assert_array_equal(robust.chosen_by(BACKUPS, other), expected)


def test_one_registry_of_reductions_serves_both_families():
    backups = jnp.array([[3.0, -1.0, 2.0, 7.0], [0.5, 0.5, 4.0, -2.0]])  # nominal last
    expected = {
        "min": np.array([-1.0, -2.0]),
        "mean": np.array([2.75, 0.75]),
        "cvar": np.array([0.5, -0.75]),  # alpha 0.5: the mean of the worst 2 of 4
        "contamination": 0.75 * np.array([7.0, -2.0]) + 0.25 * np.array([-1.0, 0.5]),
    }
    strength = {"cvar": 0.5, "contamination": 0.25}
    assert set(robust.REDUCTIONS) == set(expected)
    for name, want in expected.items():
        got = robust.reduce_models(backups, name, strength.get(name))
        np.testing.assert_allclose(got, want, rtol=1e-6)
    # The deep family's targets name every reduction (one Literal each side, kept in step).
    from robust_options.qlearning import switches

    assert set(robust.REDUCTIONS) <= set(switches.TARGETS)
    with pytest.raises(ValueError, match="reduction must be one of .* got 'median'"):
        robust.reduce_models(backups, "median")
    with pytest.raises(ValueError, match="the 'cvar' reduction needs a strength"):
        robust.reduce_models(backups, "cvar")
