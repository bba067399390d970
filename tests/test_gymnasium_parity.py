"""One-step parity of our pure-JAX physics with gymnasium's classic-control envs.

The gymnasium-side state is overwritten with ours before every step (the gymnax test
pattern), at random states, actions and *non-nominal* parameter values, so any formula
that ignores a parameter, or reads a stale derived quantity, fails here. Every field that
enters one step is varied, the termination thresholds, the velocity clips and the torque table
(two, three or four actions, the paper's two-action default included) among them, and
each test counts the cases where a hard-coded nominal value would have decided
differently, so that it cannot pass vacuously.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.envs.classic_control.acrobot import AcrobotEnv
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

from robust_options import envs

RTOL, ATOL = 1e-4, 1e-5
N_CASES = 300


def gym_cartpole(params: envs.CartPoleParams) -> CartPoleEnv:
    env = CartPoleEnv()
    for name in ("gravity", "masscart", "masspole", "length", "force_mag", "tau"):
        setattr(env, name, float(getattr(params, name)))
    env.theta_threshold_radians = float(params.theta_threshold_radians)
    env.x_threshold = float(params.x_threshold)
    # gymnasium caches these at construction; they must follow the new values.
    env.total_mass = env.masspole + env.masscart
    env.polemass_length = env.masspole * env.length
    env.kinematics_integrator = params.kinematics_integrator
    env.reset(seed=0)
    return env


def gym_acrobot(params: envs.AcrobotParams) -> AcrobotEnv:
    env = AcrobotEnv()
    for name in (
        "link_length_1",
        "link_length_2",
        "link_mass_1",
        "link_mass_2",
        "link_com_pos_1",
        "link_com_pos_2",
        "link_moi",
        "max_vel_1",
        "max_vel_2",
    ):
        setattr(env, name.upper(), float(getattr(params, name)))
    env.dt = float(params.dt)
    env.AVAIL_TORQUE = [float(t) for t in params.torques]
    env.book_or_nips = params.dynamics
    env.reset(seed=0)
    return env


def random_cartpole_params(rng: np.random.Generator, integrator: str) -> envs.CartPoleParams:
    return envs.CartPoleParams(
        gravity=rng.uniform(1.0, 20.0),
        masscart=rng.uniform(0.2, 5.0),
        masspole=rng.uniform(0.02, 2.0),
        length=rng.uniform(0.1, 5.0),
        force_mag=rng.uniform(1.0, 30.0),
        tau=rng.uniform(0.005, 0.05),
        theta_threshold_radians=rng.uniform(0.05, 0.5),
        x_threshold=rng.uniform(0.5, 4.0),
        kinematics_integrator=integrator,
    )


def random_acrobot_params(rng: np.random.Generator, dynamics: str) -> envs.AcrobotParams:
    return envs.AcrobotParams(
        link_length_1=rng.uniform(0.5, 2.0),
        link_mass_1=rng.uniform(0.5, 5.5),
        link_mass_2=rng.uniform(0.5, 3.0),
        link_com_pos_1=rng.uniform(0.2, 1.0),
        link_com_pos_2=rng.uniform(0.2, 1.0),
        link_moi=rng.uniform(0.5, 2.0),
        max_vel_1=rng.uniform(1.0, 4 * math.pi),
        max_vel_2=rng.uniform(1.0, 9 * math.pi),
        dt=rng.uniform(0.05, 0.2),
        torques=rng.uniform(-3.0, 3.0, size=rng.integers(2, 5)),  # 2-4 actions, any order
        dynamics=dynamics,
    )


def random_cartpole_state(rng: np.random.Generator) -> np.ndarray:
    """Positions and angles on both sides of every threshold that the params draw."""
    return rng.uniform([-3.5, -3.0, -0.4, -3.0], [3.5, 3.0, 0.4, 3.0]).astype(np.float32)


def random_acrobot_state(rng: np.random.Generator, params: envs.AcrobotParams) -> np.ndarray:
    """Angles anywhere; velocities up to 1.5x their clips (so clipping is exercised), at most
    the nominal clips (faster states amplify float32 rounding beyond the tolerance)."""
    vel = np.minimum(
        1.5 * np.array([params.max_vel_1, params.max_vel_2]), [4 * math.pi, 9 * math.pi]
    )
    high = [math.pi, math.pi, *vel]
    return rng.uniform(-np.array(high), high).astype(np.float32)


def angle_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance on the circle, so a wrap to +pi versus -pi counts as no error."""
    return np.abs(np.angle(np.exp(1j * (a - b))))


transition_jit = {
    "CartPole": jax.jit(envs.cartpole.transition),
    "Acrobot": jax.jit(envs.acrobot.transition),
}


@pytest.mark.parametrize("integrator", ["euler", "semi-implicit"])
def test_cartpole_one_step_parity_at_random_states_actions_and_params(integrator):
    rng = np.random.default_rng(0)
    env = envs.make("CartPole")
    nominal = env.default_params
    decided_by_the_params = {"theta": 0, "x": 0}  # a nominal threshold would decide otherwise
    terminations = 0
    for case in range(N_CASES):
        params = random_cartpole_params(rng, integrator) if case else env.default_params
        gym_env = gym_cartpole(params)
        s = random_cartpole_state(rng)
        a = int(rng.integers(2))
        gym_env.state = s.astype(np.float64)
        gym_obs, gym_reward, gym_terminated, _, _ = gym_env.step(a)
        ours = np.asarray(transition_jit["CartPole"](jnp.asarray(s), a, params))
        np.testing.assert_allclose(ours, gym_obs, rtol=RTOL, atol=ATOL, err_msg=f"{params}")
        obs, _, reward, terminated, _ = env.step_env(envs.EnvState(jnp.asarray(s), 0), a, params)
        np.testing.assert_allclose(obs, gym_obs, rtol=RTOL, atol=ATOL)
        assert float(reward) == gym_reward
        if abs(abs(gym_obs[2]) - params.theta_threshold_radians) > 1e-5 and (
            abs(abs(gym_obs[0]) - params.x_threshold) > 1e-5
        ):  # away from a threshold, float32 cannot flip the decision
            assert bool(terminated) == gym_terminated, (s, a, params)
            terminations += gym_terminated
            x_out = abs(gym_obs[0]) > float(params.x_threshold)
            theta_out = abs(gym_obs[2]) > float(params.theta_threshold_radians)
            nominal_x_out = abs(gym_obs[0]) > float(nominal.x_threshold)
            nominal_theta_out = abs(gym_obs[2]) > float(nominal.theta_threshold_radians)
            decided_by_the_params["theta"] += (not x_out) and theta_out != nominal_theta_out
            decided_by_the_params["x"] += (not theta_out) and x_out != nominal_x_out
    assert 0.2 * N_CASES < terminations < 0.8 * N_CASES
    assert min(decided_by_the_params.values()) >= 20, decided_by_the_params


@pytest.mark.parametrize("dynamics", ["book", "nips"])
def test_acrobot_one_step_parity_at_random_states_actions_and_params(dynamics):
    rng = np.random.default_rng(1)
    env = envs.make("Acrobot")
    nominal = envs.acrobot.GYMNASIUM_V1
    clipped_off_nominal = np.zeros(2, int)  # clipped at a clip other than 4 pi / 9 pi
    torque_not_a_minus_1 = 0  # torques[a] != a - 1 (gymnasium's three-action table)
    for case in range(N_CASES):
        if case >= 2:
            params = random_acrobot_params(rng, dynamics)
        elif case == 1:  # the paper's two-action default, torques [-1, +1]
            params = env.default_params.replace(dynamics=dynamics)
        else:
            params = envs.acrobot.GYMNASIUM_V1.replace(dynamics=dynamics)
        gym_env = gym_acrobot(params)
        s = random_acrobot_state(rng, params)
        a = int(rng.integers(env.num_actions(params)))
        if case == 1:
            a = 1  # torque +1, where gymnasium's three-action table has 0
        gym_env.state = s.astype(np.float64)
        gym_obs, gym_reward, gym_terminated, _, _ = gym_env.step(a)
        gym_s = gym_env.state
        ours = np.asarray(transition_jit["Acrobot"](jnp.asarray(s), a, params))
        scale = np.maximum(np.abs(gym_s), 1.0)
        assert (angle_error(ours[:2], gym_s[:2]) <= RTOL * scale[:2]).all(), (s, a, params)
        np.testing.assert_allclose(ours[2:], gym_s[2:], rtol=RTOL, atol=RTOL, err_msg=f"{params}")
        clips = np.array([params.max_vel_1, params.max_vel_2], np.float64)
        nominal_clips = np.array([nominal.max_vel_1, nominal.max_vel_2], np.float64)
        clipped_off_nominal += (np.abs(gym_s[2:]) == clips) & (np.abs(clips - nominal_clips) > 0.1)
        torque_not_a_minus_1 += abs(float(params.torques[a]) - (a - 1)) > 0.1
        obs, _, reward, terminated, _ = env.step_env(envs.EnvState(jnp.asarray(s), 0), a, params)
        np.testing.assert_allclose(obs, gym_obs, rtol=RTOL, atol=RTOL)
        height = -np.cos(gym_s[0]) - np.cos(gym_s[1] + gym_s[0])
        if abs(height - 1.0) > 1e-4:
            assert bool(terminated) == gym_terminated
            assert float(reward) == gym_reward
    assert clipped_off_nominal.min() >= 20, clipped_off_nominal
    assert torque_not_a_minus_1 >= 0.5 * N_CASES


def test_cartpole_trajectory_parity_with_resync_over_whole_episodes():
    """Reset, then follow gymnasium's own state for many steps (one-step errors do not add)."""
    params = envs.cartpole.GYMNASIUM_V1.replace(length=2.0, masspole=0.5)
    gym_env = gym_cartpole(params)
    rng = np.random.default_rng(2)
    for _ in range(5):
        gym_obs, _ = gym_env.reset(seed=int(rng.integers(1 << 30)))
        done = False
        while not done:
            a = int(rng.integers(2))
            s = jnp.asarray(gym_env.state, jnp.float32)
            gym_obs, _gym_reward, done, _, _ = gym_env.step(a)
            np.testing.assert_allclose(
                transition_jit["CartPole"](s, a, params), gym_obs, rtol=RTOL, atol=ATOL
            )


def test_default_params_are_the_papers_and_gymnasium_v1_is_one_field_away():
    assert int(envs.make("CartPole").default_params.max_steps_in_episode) == 200
    assert int(envs.cartpole.GYMNASIUM_V1.max_steps_in_episode) == 500
    assert envs.CartPoleParams().replace(max_steps_in_episode=500) == envs.cartpole.GYMNASIUM_V1
    acro = envs.make("Acrobot")
    assert acro.num_actions(acro.default_params) == 2
    np.testing.assert_array_equal(acro.default_params.torques, [-1.0, 1.0])
    assert acro.num_actions(envs.acrobot.GYMNASIUM_V1) == 3
    assert int(acro.default_params.max_steps_in_episode) == 500
