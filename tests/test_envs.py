"""The functional env API: vmapping over params, auto-reset, termination vs truncation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robust_options import envs

ENV_NAMES = ["CartPole", "Acrobot"]


def random_states(env, key, n):
    keys = jax.random.split(key, n)
    s = jax.vmap(env.sample_initial, in_axes=(0, None))(keys, env.default_params)
    return s * 20.0  # spread well beyond the reset box


def param_batch(name, n):
    if name == "CartPole":
        return envs.sets.grid(envs.CartPoleParams(), length=np.linspace(0.5, 5.0, n)).params
    return envs.sets.grid(envs.AcrobotParams(), link_mass_1=np.linspace(1.0, 5.5, n)).params


@pytest.mark.parametrize("name", ENV_NAMES)
def test_vmapped_params_equal_a_python_loop(name):
    env = envs.make(name)
    batch = param_batch(name, 7)
    s = random_states(env, jax.random.key(0), 1)[0]
    vmapped = jax.jit(jax.vmap(env.transition, in_axes=(None, None, 0)))(s, 1, batch)
    looped = [env.transition(s, 1, jax.tree.map(lambda x, i=i: x[i], batch)) for i in range(7)]
    np.testing.assert_allclose(vmapped, np.stack(looped), rtol=1e-6, atol=1e-6)
    assert len({tuple(np.round(np.asarray(v), 6)) for v in vmapped}) == 7  # params matter


@pytest.mark.parametrize("name", ENV_NAMES)
def test_step_vmaps_over_keys_states_actions_and_params_at_once(name):
    env = envs.make(name)
    n = 16
    batch = param_batch(name, n)
    keys = jax.random.split(jax.random.key(1), n)
    obs, state = jax.vmap(env.reset)(keys, batch)
    actions = jnp.arange(n) % env.num_actions(env.default_params)
    out = jax.jit(jax.vmap(env.step))(keys, state, actions, batch)
    for i in range(n):
        p_i = jax.tree.map(lambda x, i=i: x[i], batch)
        s_i = jax.tree.map(lambda x, i=i: x[i], state)
        ref = env.step(keys[i], s_i, actions[i], p_i)
        np.testing.assert_allclose(out[0][i], ref[0], rtol=1e-5, atol=1e-6)
        assert out[2][i] == ref[2]
    assert obs.shape == (n, env.observation_size)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_changing_param_values_never_retraces(name):
    env = envs.make(name)
    step = jax.jit(env.step)
    _obs, state = env.reset(jax.random.key(0))
    field = "length" if name == "CartPole" else "link_mass_1"
    for value in (1.0, 2.0, 3.5, 5.0):
        step(jax.random.key(0), state, 1, env.default_params.replace(**{field: value}))
    assert step._cache_size() == 1


def run_episode(env, params, policy, key):
    """Steps until done; returns the step's outputs and the auto-reset state."""
    obs, state = env.reset(key, params)
    step = jax.jit(env.step)
    for t in range(10_000):
        key, sub = jax.random.split(key)
        obs, state, _reward, done, info = step(sub, state, policy(obs), params)
        if done:
            return t + 1, obs, state, info
    raise AssertionError("episode never ended")


def test_truncation_at_the_time_limit_is_not_termination():
    env = envs.make("CartPole")
    params = env.default_params.replace(max_steps_in_episode=50)
    balance = lambda obs: int(obs[2] + 0.5 * obs[3] > 0)  # keeps the pole up for 50 steps
    length, obs, state, info = run_episode(env, params, balance, jax.random.key(3))
    assert length == 50
    assert bool(info["truncated"]) and not bool(info["terminated"])
    assert int(state.time) == 0  # auto-reset happened
    assert not np.allclose(obs, info["final_observation"])
    np.testing.assert_allclose(info["final_state"].physics, info["final_observation"])


def test_falling_pole_terminates_without_truncation():
    env = envs.make("CartPole")
    length, _, _state, info = run_episode(env, env.default_params, lambda obs: 1, jax.random.key(4))
    assert length < 200
    assert bool(info["terminated"]) and not bool(info["truncated"])
    final = np.asarray(info["final_state"].physics)
    assert abs(final[2]) > float(env.default_params.theta_threshold_radians)


@pytest.mark.parametrize("torques", [(-1.0, 1.0), (-1.0, 0.0, 1.0), (0.5, -2.0, 3.0, 0.0)])
def test_acrobot_torque_is_the_params_table_entry(torques):
    """From rest at the bottom, over a short step, dtheta = dt * torque * [-d2/d1, 1] / den.

    With both angles and velocities zero, the gravity and Coriolis terms vanish, so the
    accelerations are linear in the torque: ddtheta2 = torque / (m2 lc2^2 + I - d2^2 / d1)
    and ddtheta1 = -d2 / d1 * ddtheta2, where at the nominal links d1 = 4.5, d2 = 1.75.
    """
    dt = 1e-3
    params = envs.AcrobotParams(torques=torques, dt=dt)
    d1, d2 = 0.25 + (1 + 0.25 + 2 * 0.5) + 2, 0.25 + 0.5 + 1
    den = 0.25 + 1 - d2**2 / d1
    assert envs.make("Acrobot").num_actions(params) == len(torques)
    for a, torque in enumerate(torques):
        s_next = np.asarray(envs.acrobot.transition(jnp.zeros(4), a, params))
        expected = dt * torque / den * np.array([-d2 / d1, 1.0])
        np.testing.assert_allclose(s_next[2:], expected, rtol=1e-3, atol=1e-9, err_msg=f"a={a}")
        np.testing.assert_allclose(s_next[:2], dt / 2 * expected, rtol=1e-2, atol=1e-9)


def test_acrobot_velocities_are_clipped_at_the_params_clips():
    s = jnp.array([0.0, 0.0, 30.0, -30.0])  # beyond both nominal clips (4 pi, 9 pi)
    params = envs.AcrobotParams(dt=1e-3)  # one short step: the velocities barely change
    tight = envs.acrobot.transition(s, 0, params.replace(max_vel_1=2.0, max_vel_2=3.0))
    np.testing.assert_array_equal(tight[2:], np.float32([2.0, -3.0]))
    loose = envs.acrobot.transition(s, 0, params.replace(max_vel_1=50.0, max_vel_2=60.0))
    np.testing.assert_allclose(loose[2:], [30.0, -30.0], rtol=0.02)  # not clipped at all
    nominal = envs.acrobot.transition(s, 0, params)
    np.testing.assert_allclose(nominal[2:], np.float32([4 * np.pi, -9 * np.pi]))


def test_cartpole_termination_thresholds_are_the_params():
    env = envs.make("CartPole")
    params = env.default_params.replace(tau=1e-6)  # one step leaves the state where it is
    for s, field, inside, outside in [
        ([0.0, 0.0, 0.3, 0.0], "theta_threshold_radians", 0.35, 0.25),  # nominal 12 deg: out
        ([0.0, 0.0, -0.1, 0.0], "theta_threshold_radians", 0.15, 0.05),  # nominal: in
        ([3.0, 0.0, 0.0, 0.0], "x_threshold", 3.5, 2.5),  # nominal 2.4: out
        ([-1.0, 0.0, 0.0, 0.0], "x_threshold", 1.5, 0.5),  # nominal: in
    ]:
        state = envs.EnvState(jnp.asarray(s), jnp.int32(0))
        for threshold, expected in [(inside, False), (outside, True)]:
            p = params.replace(**{field: threshold})
            assert bool(env.is_terminal(jnp.asarray(s), p)) == expected, (s, field, threshold)
            terminated = env.step_env(state, 1, p)[3]
            assert bool(terminated) == expected, (s, field, threshold)


def test_acrobot_reaching_the_goal_terminates_with_reward_zero():
    env = envs.make("Acrobot")
    params = env.default_params
    # Start just below the goal line with both links swinging up.
    s = jnp.array([2.9, 0.0, 2.0, 0.0])
    _, _, reward, terminated, truncated = env.step_env(envs.EnvState(s, jnp.int32(0)), 1, params)
    assert bool(terminated) and not bool(truncated) and float(reward) == 0.0
    _, _, reward, terminated, _ = env.step_env(envs.EnvState(jnp.zeros(4), jnp.int32(0)), 1, params)
    assert not bool(terminated) and float(reward) == -1.0


@pytest.mark.parametrize("name", ENV_NAMES)
def test_auto_reset_resamples_the_initial_state(name):
    env = envs.make(name)
    params = env.default_params.replace(max_steps_in_episode=1)  # every step ends an episode
    _obs, state = env.reset(jax.random.key(0), params)
    keys = jax.random.split(jax.random.key(5), 64)
    step = jax.jit(env.step)
    starts = np.stack([np.asarray(step(k, state, 0, params)[1].physics) for k in keys])
    assert len(np.unique(starts.round(7), axis=0)) == 64  # a fresh draw every time
    bound = float(params.reset_bound)
    assert np.all(np.abs(starts) <= bound)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_reset_distribution_is_uniform_on_the_reset_box(name):
    env = envs.make(name)
    keys = jax.random.split(jax.random.key(6), 20_000)
    s = np.asarray(jax.vmap(env.sample_initial, in_axes=(0, None))(keys, env.default_params))
    b = float(env.default_params.reset_bound)
    assert s.min() >= -b and s.max() < b
    # Mean 0 and variance b^2/3 per variable, within 5 standard errors.
    np.testing.assert_allclose(s.mean(0), 0.0, atol=5 * b / np.sqrt(3 * len(s)))
    np.testing.assert_allclose(s.var(0), b**2 / 3, rtol=0.05)
    # The four variables are independent draws, not copies of one another.
    corr = np.corrcoef(s.T)
    assert np.abs(corr[~np.eye(4, dtype=bool)]).max() < 0.05
    # Each variable fills its 2^16-point grid, and no two keys share a state.
    assert len(np.unique(s[:, 0])) > 15_000
    assert len(np.unique(s, axis=0)) == len(s)


def test_reset_works_with_other_key_implementations():
    env = envs.make("CartPole")
    for impl in ("threefry2x32", "rbg", "unsafe_rbg"):
        keys = jax.random.split(jax.random.key(0, impl=impl), 100)
        s = np.asarray(jax.vmap(env.reset)(keys)[1].physics)
        assert np.all(np.abs(s) < 0.05) and len(np.unique(s, axis=0)) == 100


def test_make_rejects_unknown_names():
    with pytest.raises(ValueError, match="'Pong'.*Acrobot.*CartPole"):
        envs.make("Pong")


def test_observations_are_float32_with_the_declared_size():
    for name in ENV_NAMES:
        env = envs.make(name)
        obs, _ = env.reset(jax.random.key(0))
        assert obs.dtype == jnp.float32 and obs.shape == (env.observation_size,)


def test_unrolled_threefry_block_is_bit_identical_to_jax():
    from jax.extend.random import threefry_2x32

    from robust_options.envs.environment import random_64_bits, threefry_2x32_block

    keys = jax.random.split(jax.random.key(11), 10_000)
    data = jax.vmap(jax.random.key_data)(keys)
    ours = jax.jit(
        jax.vmap(lambda d: jnp.stack(threefry_2x32_block(d, jnp.uint32(0), jnp.uint32(1))))
    )
    ref = jax.vmap(lambda d: threefry_2x32(d, jnp.arange(2, dtype=jnp.uint32)))
    np.testing.assert_array_equal(ours(data), ref(data))
    np.testing.assert_array_equal(jax.vmap(random_64_bits)(keys), ref(data))


def test_acrobot_floor_mod_is_jnp_mod_bit_for_bit_within_three_periods():
    # the wrap's remainder without XLA's remainder op (a scalar libm call on CPU)
    period = np.float32(2 * np.pi)
    near = np.float32([k * period for k in (-2, -1, 1, 2)])  # (0 and denormals: in range)
    y = np.concatenate(
        [
            np.random.default_rng(0).uniform(-3 * period, 3 * period, 100_000),
            np.nextafter(near, np.float32(np.inf)),
            np.nextafter(near, -np.float32(np.inf)),
            [-1e-3, 1e-3, 3 * period - 1e-5],
        ]
    ).astype(np.float32)
    got = np.asarray(jax.jit(lambda y: envs.acrobot.floor_mod(y, period))(y))
    want = np.asarray(jax.jit(lambda y: jnp.mod(y, period))(y))
    np.testing.assert_array_equal(got, want)  # -0.0 == 0.0: a signed zero adds alike to low
    far = np.random.default_rng(1).uniform(-1e3, 1e3, 100_000).astype(np.float32)
    got = np.asarray(jax.jit(lambda y: envs.acrobot.floor_mod(y, period))(far))
    want = np.asarray(jax.jit(lambda y: jnp.mod(y, period))(far))
    assert np.all((got >= 0) & (got < period))
    np.testing.assert_allclose(got, want, rtol=0, atol=float(np.spacing(period)))
