"""Pendulum: one-step parity with gymnasium's ``Pendulum-v1`` at random states, actions and
non-nominal params; the cost-in-state reward; truncation at 200 steps; vmap over params;
validation; the continuous-action interface and the task's default box (mass x length).

As in ``test_gymnasium_parity.py``, gymnasium's state is overwritten with ours before every
step, every field that enters a step is varied, and the test counts the cases where a
hard-coded nominal clip would have decided differently, so that it cannot pass vacuously.
"""

import math

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robust_options import envs
from robust_options.envs import boxes, pendulum, sets, tasks

RTOL, ATOL = 1e-4, 1e-5
N_CASES = 300
NOMINAL = envs.PendulumParams()
transition = jax.jit(pendulum.transition)


def random_params(rng: np.random.Generator) -> envs.PendulumParams:
    return envs.PendulumParams(
        max_speed=rng.uniform(2.0, 12.0),
        max_torque=rng.uniform(0.5, 4.0),
        dt=rng.uniform(0.01, 0.1),
        g=rng.uniform(1.0, 20.0),
        m=rng.uniform(0.3, 3.0),
        l=rng.uniform(0.3, 2.0),
    )


def stack(models: list) -> envs.PendulumParams:
    """A batch of models (leading axis = models) from a list of single models."""
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *models)


@pytest.fixture(scope="module")
def gym_env():
    env = gymnasium.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    return env


def test_one_step_parity_at_random_states_actions_and_params(gym_env):
    rng = np.random.default_rng(0)
    models = [NOMINAL] + [random_params(rng) for _ in range(N_CASES - 1)]
    max_speed = np.array([float(p.max_speed) for p in models])
    max_torque = np.array([float(p.max_torque) for p in models])
    # Angles beyond one turn (gymnasium's state is not wrapped), speeds beyond the clip,
    # torques up to twice theirs; a junk cost entry, which nothing may read.
    s = np.stack(
        [
            rng.uniform(-3 * math.pi, 3 * math.pi, N_CASES),
            rng.uniform(-1.3, 1.3, N_CASES) * max_speed,
            rng.uniform(-100.0, 100.0, N_CASES),
        ],
        axis=1,
    ).astype(np.float32)
    a = (rng.uniform(-2.0, 2.0, N_CASES) * max_torque).astype(np.float32)[:, None]

    env = envs.make("Pendulum")
    state = envs.EnvState(jnp.asarray(s), jnp.zeros(N_CASES, jnp.int32))
    obs, next_state, reward, terminated, truncated = jax.jit(jax.vmap(env.step_env))(
        state, jnp.asarray(a), stack(models)
    )
    obs, physics, reward = (np.asarray(x) for x in (obs, next_state.physics, reward))
    assert obs.dtype == reward.dtype == np.float32
    assert not np.asarray(terminated).any() and not np.asarray(truncated).any()

    torque_clipped_off_nominal = speed_clipped_off_nominal = 0
    for i, params in enumerate(models):
        for name in ("max_speed", "max_torque", "dt", "g", "m", "l"):
            setattr(gym_env, name, float(getattr(params, name)))
        gym_env.state = s[i, :2].astype(np.float64)
        gym_obs, gym_reward, gym_terminated, gym_truncated, _ = gym_env.step(a[i])
        np.testing.assert_allclose(obs[i], gym_obs, rtol=RTOL, atol=ATOL, err_msg=f"{params}")
        np.testing.assert_allclose(physics[i, :2], gym_env.state, rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(reward[i], gym_reward, rtol=RTOL, atol=ATOL)
        np.testing.assert_allclose(physics[i, 2], -gym_reward, rtol=RTOL, atol=ATOL)
        assert not gym_terminated and not gym_truncated
        u = abs(float(a[i, 0]))
        # a clip at the nominal 2 N m would have given another torque
        torque_clipped_off_nominal += u > max_torque[i] and abs(min(u, 2.0) - max_torque[i]) > 0.1
        speed_clipped_off_nominal += abs(abs(gym_env.state[1]) - max_speed[i]) < 1e-9 and (
            abs(max_speed[i] - 8.0) > 0.5
        )
    assert torque_clipped_off_nominal >= 30, torque_clipped_off_nominal
    assert speed_clipped_off_nominal >= 20, speed_clipped_off_nominal


def test_a_scalar_torque_acts_as_a_vector_of_one_and_the_old_cost_is_not_read():
    s = jnp.array([0.3, -1.2, 5.0], jnp.float32)
    vector = transition(s, jnp.array([0.7]), NOMINAL)
    np.testing.assert_array_equal(vector, transition(s, jnp.float32(0.7), NOMINAL))
    np.testing.assert_array_equal(vector, transition(s.at[2].set(0.0), jnp.array([0.7]), NOMINAL))
    # the stored cost is that of the pre-step state and the clipped torque (3 -> 2 N m)
    expected = 0.3**2 + 0.1 * 1.2**2 + 0.001 * 2.0**2
    cost = transition(s, jnp.array([3.0]), NOMINAL)[2]
    np.testing.assert_allclose(cost, expected, rtol=1e-6)
    np.testing.assert_array_equal(pendulum.reward(vector, False, NOMINAL), -vector[2])


def test_episodes_truncate_at_200_steps_never_terminate_and_reset_with_cost_zero():
    env = envs.make("Pendulum")
    params = env.default_params
    obs, state = env.reset(jax.random.key(0), params)
    assert obs.shape == (env.observation_size,) and float(state.physics[2]) == 0.0

    def step(carry, key):
        state = carry
        act_key, step_key = jax.random.split(key)
        a = jax.random.uniform(act_key, (env.action_size,), minval=-2.0, maxval=2.0)
        _, state, reward, done, info = env.step(step_key, state, a, params)
        out = (done, info["terminated"], info["truncated"], state.time, state.physics, reward)
        return state, out

    keys = jax.random.split(jax.random.key(1), 450)
    _, (done, terminated, truncated, time, physics, reward) = jax.jit(
        lambda s, k: jax.lax.scan(step, s, k)
    )(state, keys)
    ends = np.flatnonzero(np.asarray(done))
    np.testing.assert_array_equal(ends, [199, 399])
    np.testing.assert_array_equal(np.asarray(truncated), np.asarray(done))
    assert not np.asarray(terminated).any()
    assert (np.asarray(time)[ends] == 0).all() and (np.asarray(physics)[ends, 2] == 0).all()
    reward = np.asarray(reward)
    assert (reward <= 0).all() and (reward >= envs.TASKS["Pendulum"].reward_per_step).all()


def test_the_reset_draw_is_gymnasiums_uniform_box():
    env = envs.make("Pendulum")
    keys = jax.random.split(jax.random.key(2), 4096)
    draw = jax.jit(jax.vmap(env.sample_initial, in_axes=(0, None)))
    s = np.asarray(draw(keys, env.default_params))
    assert (s[:, 0] >= -math.pi).all() and (s[:, 0] < math.pi).all()
    assert (s[:, 1] >= -1.0).all() and (s[:, 1] < 1.0).all()
    assert (s[:, 2] == 0).all()
    assert s[:, 0].min() < -3.1 and s[:, 0].max() > 3.1 and abs(s[:, 0].mean()) < 0.15
    assert s[:, 1].min() < -0.99 and s[:, 1].max() > 0.99 and abs(s[:, 1].mean()) < 0.05


def test_vmap_over_params_equals_a_loop_over_models():
    masses, lengths = [0.5, 1.0, 2.0], [0.5, 1.5, 1.0]
    batch = sets.from_values(NOMINAL, m=masses, l=lengths).params
    s, a = jnp.array([2.0, 1.0, 0.0], jnp.float32), jnp.array([1.5])
    together = jax.jit(jax.vmap(pendulum.transition, in_axes=(None, None, 0)))(s, a, batch)
    for i, (mass, length) in enumerate(zip(masses, lengths, strict=True)):
        alone = transition(s, a, NOMINAL.replace(m=mass, l=length))
        np.testing.assert_allclose(together[i], alone, rtol=1e-6)
    assert len({float(v) for v in together[:, 1]}) == 3  # the models step differently


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"m": 0.0}, r"PendulumParams\.m must be > 0"),
        ({"l": -1.0}, r"PendulumParams\.l must be > 0"),
        ({"dt": 0.0}, r"PendulumParams\.dt must be > 0"),
        ({"max_torque": math.nan}, r"PendulumParams\.max_torque must be > 0"),
        ({"max_speed": 0.0}, r"PendulumParams\.max_speed must be > 0"),
        ({"g": -1.0}, r"PendulumParams\.g must be >= 0"),
        ({"max_steps_in_episode": 1.5}, r"PendulumParams\.max_steps_in_episode must be an int"),
    ],
)
def test_non_physical_params_raise_naming_the_field(changes, message):
    with pytest.raises(ValueError, match=message):
        envs.PendulumParams(**changes)
    with pytest.raises(ValueError, match=message):
        NOMINAL.replace(**changes)


def test_the_actions_are_continuous_and_num_actions_says_so():
    env = envs.make("Pendulum")
    assert env.continuous and env.action_size == 1 and env.action_high == 2.0
    assert env.observation_size == 3 and env.name == "Pendulum"
    # the default model is gymnasium's Pendulum-v1, field by field (its time limit: the spec's)
    gym = gymnasium.make("Pendulum-v1")
    fields = ("max_speed", "max_torque", "dt", "g", "m", "l")
    theirs = {n: getattr(gym.unwrapped, n) for n in fields}
    theirs["max_steps_in_episode"] = gym.spec.max_episode_steps
    assert theirs == dict(max_speed=8, max_torque=2.0, dt=0.05, g=10.0, m=1.0, l=1.0,
                          max_steps_in_episode=200)  # fmt: skip
    ours = {n: float(getattr(env.default_params, n)) for n in theirs}
    assert ours == pytest.approx(theirs, rel=1e-7)  # float32 fields
    with pytest.raises(ValueError, match=r"continuous.*action_size=1.*-2\.0, 2\.0"):
        env.num_actions(env.default_params)
    for name in ("CartPole", "Acrobot"):
        assert not envs.make(name).continuous


def test_the_task_and_its_default_box_of_mass_and_length():
    task = envs.TASKS["Pendulum"]
    assert task is pendulum.TASK and envs.REGISTRY["Pendulum"] is envs.Pendulum
    assert task.field == "m" and task.range == (0.5, 2.0) and task.nominal == 1.0
    assert task.grid == (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
    # the worst step's reward: the rod hanging down (angle pi), at full speed and torque
    worst = -(math.pi**2 + 0.1 * 8.0**2 + 0.001 * 2.0**2)
    assert worst == pytest.approx(-16.2736044, abs=1e-7)
    gym = gymnasium.make("Pendulum-v1")
    gym.reset(seed=0)
    gym.unwrapped.state = np.array([math.pi, 8.0])
    assert gym.step(np.array([2.0], np.float32))[1] == pytest.approx(worst, rel=1e-6)
    assert task.reward_per_step == pytest.approx(worst, rel=1e-12)
    low, high = task.return_range(200)
    assert low == pytest.approx(200 * -16.2736044, abs=1e-4) and high == 0.0
    made = boxes.paper_box("Pendulum")
    assert made.fields == ("m", "l") and made.bounds == {"m": (0.5, 2.0), "l": (0.5, 1.5)}
    assert made.nominal == NOMINAL
    # CartPole and Acrobot keep the paper's 1-D range
    assert boxes.paper_box("CartPole").bounds == {"length": (0.5, 5.0)}
    assert boxes.paper_box("Acrobot").bounds == {"link_mass_1": (1.0, 5.0)}
    corner = made.at_unit(jnp.array([1.0, 0.0]))
    assert float(corner.m) == 2.0 and float(corner.l) == 0.5


def test_a_task_box_must_name_fields_of_its_params():
    good = dict(name="Pendulum", params_type=envs.PendulumParams, field="m", unit="kg",
                range=(0.5, 2.0), distribution=tasks.Uniform(0.5, 2.0),
                grid=tasks.linspace(0.5, 2.0, 3), solved=-200.0, reward_per_step=-16.0)  # fmt: skip
    assert tasks.TaskSpec(**good).box == ()
    with pytest.raises(ValueError, match="no field 'mass'"):
        tasks.TaskSpec(**good, box=(("mass", 0.5, 2.0),))
    with pytest.raises(ValueError, match="low < high"):
        tasks.TaskSpec(**good, box=(("m", 2.0, 0.5),))
    with pytest.raises(ValueError, match="twice"):
        tasks.TaskSpec(**good, box=(("m", 0.5, 2.0), ("m", 0.5, 1.0)))


def test_the_deep_dqn_config_refuses_a_continuous_task():
    from robust_options.qlearning.config import DQNConfig

    with pytest.raises(ValueError, match="Pendulum's are continuous"):
        DQNConfig(tasks=("Pendulum",))


def test_checked_mode_refuses_a_non_finite_or_misshapen_torque():
    env = envs.checked(envs.make("Pendulum"))
    _, state = env.reset(jax.random.key(0))
    env.step(jax.random.key(1), state, jnp.array([1.0]))  # a valid torque passes
    with pytest.raises(Exception, match="Pendulum action must be finite"):
        env.step(jax.random.key(1), state, jnp.array([jnp.nan]))
    with pytest.raises(ValueError, match="takes 1 action reals"):
        env.step(jax.random.key(1), state, jnp.zeros(2))
