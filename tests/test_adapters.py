"""The gymnasium and brax adapters: API conformance, dynamics, seeding, time limits."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training
from gymnasium.utils.env_checker import check_env

from robust_options import envs
from robust_options.envs import gymnasium_adapter, sets  # noqa: F401  (registers the ids)
from robust_options.envs.brax_adapter import BraxEnv
from robust_options.envs.environment import EnvState

CARTPOLE, ACROBOT = "robust_options/CartPole-v0", "robust_options/Acrobot-v0"
NAMES = {CARTPOLE: "CartPole", ACROBOT: "Acrobot"}
# Non-nominal models whose one-step dynamics differ visibly from the nominal ones.
OFF_NOMINAL = {
    CARTPOLE: {"length": 2.0, "masspole": 0.3, "force_mag": 15.0},
    ACROBOT: {"link_mass_1": 3.0, "link_com_pos_2": 0.8, "torques": (-1.0, 0.0, 1.0)},
}


def functional_rollout(env_id: str, kwargs: dict, physics: np.ndarray, actions: list[int]):
    """Observations of ``step_env`` from ``physics`` under ``actions``, at the same params."""
    env = envs.make(NAMES[env_id])
    params = env.default_params.replace(**kwargs)
    state = EnvState(physics=jnp.asarray(physics), time=jnp.zeros((), jnp.int32))
    step_env = jax.jit(env.step_env)
    observations = []
    for a in actions:
        obs, state, *_ = step_env(state, jnp.int32(a), params)
        observations.append(np.asarray(obs))
    return np.stack(observations)


# ---- lazy imports ------------------------------------------------------------------------


def run_python(code: str) -> list[str]:
    """Runs ``code`` in a fresh interpreter; returns what it printed after ``result:``."""
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()  # brax prints import notices of its own
    return [word for line in lines if line.startswith("result:") for word in line.split()[1:]]


def test_importing_envs_imports_neither_gymnasium_nor_brax():
    out = run_python("""
        import sys
        import jax
        import robust_options.envs as envs
        envs.make("Acrobot").reset(jax.random.key(0))
        print("result:", "gymnasium" in sys.modules, "brax" in sys.modules)
        from robust_options.envs.brax_adapter import BraxEnv  # brax, still no gymnasium
        print("result:", "gymnasium" in sys.modules, "brax" in sys.modules)
        print("result:", envs.brax_adapter.BraxEnv is BraxEnv)
    """)
    assert out == ["False", "False", "False", "True", "True"]


@pytest.mark.parametrize(
    "imports, prefix",
    [
        ("import gymnasium; import robust_options.envs.gymnasium_adapter", ""),
        ("import gymnasium", "robust_options.envs.gymnasium_adapter:"),  # gymnasium imports it
    ],
)
def test_gymnasium_ids_are_registered_by_the_adapter(imports, prefix):
    out = run_python(f"""
        {imports}
        import sys
        env = gymnasium.make("{prefix}{CARTPOLE}", length=2.0)
        print("result:", float(env.unwrapped.params.length))
        print("result:", gymnasium.make("{ACROBOT}").action_space.n)
        adapter = sys.modules["robust_options.envs.gymnasium_adapter"]
        print("result:", adapter.GymnasiumEnv is type(env.unwrapped))
    """)
    assert out == ["2.0", "2", "True"]


# ---- gymnasium ---------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", [CARTPOLE, ACROBOT])
@pytest.mark.parametrize("off_nominal", [False, True])
def test_check_env_passes(env_id, off_nominal):
    env = gymnasium.make(env_id, **(OFF_NOMINAL[env_id] if off_nominal else {}))
    check_env(env.unwrapped)
    check_env(env)


def test_spaces_follow_params():
    acrobot = gymnasium.make(ACROBOT)
    assert acrobot.action_space == gymnasium.spaces.Discrete(2)  # the paper's two torques
    assert gymnasium.make(ACROBOT, torques=(-1.0, 0.0, 1.0)).action_space.n == 3
    np.testing.assert_allclose(acrobot.observation_space.high[4:], [4 * np.pi, 9 * np.pi])
    clipped = gymnasium.make(ACROBOT, max_vel_1=2.0, max_vel_2=3.0)
    np.testing.assert_allclose(clipped.observation_space.high[4:], [2.0, 3.0])
    cartpole = gymnasium.make(CARTPOLE, x_threshold=3.0, theta_threshold_radians=0.3)
    assert cartpole.action_space == gymnasium.spaces.Discrete(2)
    assert cartpole.observation_space.high[0] == pytest.approx(6.0)
    assert cartpole.observation_space.high[2] == pytest.approx(0.6)
    assert cartpole.observation_space.dtype == np.float32


@pytest.mark.parametrize("env_id", [CARTPOLE, ACROBOT])
def test_make_kwargs_change_the_dynamics(env_id):
    kwargs = OFF_NOMINAL[env_id]
    env = gymnasium.make(env_id, **kwargs)
    _, info = env.reset(seed=3)
    actions = [1, 0, 1, 1, 0, 0, 1, 0]
    observations = np.stack([env.step(a)[0] for a in actions])
    expected = functional_rollout(env_id, kwargs, info["physics"], actions)
    np.testing.assert_allclose(observations, expected, rtol=1e-6, atol=1e-6)
    nominal = functional_rollout(env_id, {}, info["physics"], actions)
    assert np.abs(observations - nominal).max() > 1e-3  # the kwargs did reach the physics


@pytest.mark.parametrize("env_id", [CARTPOLE, ACROBOT])
def test_same_seed_same_trajectory_different_seeds_differ(env_id):
    def trajectory(seed):
        env = gymnasium.make(env_id)
        env.action_space.seed(0)
        first, _ = env.reset(seed=seed)
        steps = [env.step(env.action_space.sample())[0] for _ in range(5)]
        second, _ = env.reset()  # unseeded: continues the seeded stream
        return np.stack([first, *steps, second])

    a, b, c = trajectory(7), trajectory(7), trajectory(8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[0], c[0])
    assert not np.allclose(a[0], a[-1])  # the second reset is a new draw


@pytest.mark.parametrize("env_id", [CARTPOLE, ACROBOT])
def test_time_limit_is_truncation_not_termination(env_id):
    env = gymnasium.make(env_id, max_steps_in_episode=5)
    assert env.spec.max_episode_steps is None  # no gymnasium TimeLimit: one limit only
    env.reset(seed=0)
    flags = [env.step(t % 2)[2:4] for t in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]


def test_default_time_limit_is_the_params():
    assert gymnasium.make(CARTPOLE).unwrapped.params.max_steps_in_episode == 200
    assert gymnasium.make(ACROBOT).unwrapped.params.max_steps_in_episode == 500


def test_errors_name_the_bad_value():
    with pytest.raises(ValueError, match="lenght"):
        gymnasium.make(CARTPOLE, lenght=2.0)
    with pytest.raises(ValueError, match=r"length must be > 0.*-1\.0"):
        gymnasium.make(CARTPOLE, length=-1.0)
    with pytest.raises(ValueError, match="link_mass_1 must hold one model"):
        gymnasium.make(ACROBOT, link_mass_1=[1.0, 2.0])
    with pytest.raises(ValueError, match="render_mode='rgb_array'"):
        gymnasium.make(CARTPOLE, render_mode="rgb_array")
    env = gymnasium.make(ACROBOT).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action 2 is not in"):
        env.step(2)


def test_step_compiles_once():
    env = gymnasium.make(CARTPOLE).unwrapped
    env.reset(seed=0)
    for action in [0, np.int64(1), np.array(0), 1]:
        env.step(action)
    env.reset(seed=1)
    env.step(0)
    assert env._step._cache_size() == 1
    assert env._reset._cache_size() == 1


# ---- brax --------------------------------------------------------------------------------


def rollout(env, num_envs: int, num_steps: int, num_actions: int, seed: int = 0):
    """Jitted random-action rollout of a batched brax env; per-step states, stacked."""

    def run(key):
        reset_key, action_key = jax.random.split(key)
        state = env.reset(jax.random.split(reset_key, num_envs))

        def body(state, key):
            action = jax.random.randint(key, (num_envs,), 0, num_actions)
            state = env.step(state, action)
            return state, state

        return jax.lax.scan(body, state, jax.random.split(action_key, num_steps))[1]

    return jax.jit(run)(jax.random.PRNGKey(seed))


@pytest.mark.parametrize(
    "name, wrap",
    [
        ("CartPole", "explicit"),  # random CartPole episodes: terminations and truncations
        ("Acrobot", "wrap_for_training"),  # random Acrobot episodes: truncations
    ],
)
def test_brax_training_wrappers_run(name, wrap):
    env = envs.make(name)
    params = env.default_params.replace(max_steps_in_episode=12)
    length = int(params.max_steps_in_episode)
    base = BraxEnv(env, params)
    if wrap == "explicit":
        wrapped = training.VmapWrapper(base)
        wrapped = training.EpisodeWrapper(wrapped, episode_length=length, action_repeat=1)
        wrapped = training.AutoResetWrapper(wrapped)
    else:
        wrapped = training.wrap(base, episode_length=length)
    states = rollout(wrapped, num_envs=16, num_steps=300, num_actions=base.action_size)

    steps, done, truncation = states.info["steps"], states.done, states.info["truncation"]
    terminated = done * (1 - truncation)
    assert truncation.sum() > 0
    # truncation exactly at the episode length, never earlier, and only there
    np.testing.assert_array_equal(truncation, (steps == length) & (terminated == 0))
    np.testing.assert_array_equal(done, (steps == length) | (terminated == 1))
    if name == "CartPole":
        assert ((terminated == 1) & (steps < length)).sum() > 0
    # our EnvState rides in pipeline_state: its clock restarts where brax auto-resets
    np.testing.assert_array_equal(states.pipeline_state.time, np.where(done, 0, steps))
    assert states.obs.shape == (300, 16, env.observation_size)


@pytest.mark.parametrize("name", ["CartPole", "Acrobot"])
def test_brax_step_is_step_env_without_truncation(name):
    env = envs.make(name)
    params = env.default_params
    adapter = BraxEnv(env, params)
    key_s, key_a = jax.random.split(jax.random.PRNGKey(1))
    physics = jax.random.uniform(key_s, (64, 4), minval=-0.2, maxval=0.2)
    # one step before the time limit: step_env truncates, the adapter must not
    time = jnp.full((64,), params.max_steps_in_episode - 1, jnp.int32)
    actions = jax.random.randint(key_a, (64,), 0, env.num_actions(params))
    states = jax.vmap(adapter.reset)(jax.random.split(key_s, 64))
    states = states.replace(pipeline_state=EnvState(physics=physics, time=time))
    out = jax.jit(jax.vmap(adapter.step))(states, actions)
    step_env = jax.jit(jax.vmap(lambda state, a: env.step_env(state, a, params)))
    obs, next_state, reward, terminated, truncated = step_env(states.pipeline_state, actions)
    assert truncated.all()
    np.testing.assert_allclose(out.obs, obs, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(out.pipeline_state.physics, next_state.physics, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(out.reward, reward)
    np.testing.assert_array_equal(out.done, terminated.astype(np.float32))


def test_brax_per_env_params_by_randomization_fn():
    env = envs.make("CartPole")
    models = sets.grid(env.default_params, length=[0.5, 1.0, 2.0, 4.0])
    batched = models.params

    def randomization_fn(sys):
        del sys
        return batched, jax.tree.map(lambda _: 0, batched)

    wrapped = training.wrap(BraxEnv(env), episode_length=200, randomization_fn=randomization_fn)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    state = jax.jit(wrapped.step)(state, jnp.ones(4, jnp.int32))
    start = state.info["first_pipeline_state"]
    for i in range(4):
        obs, *_ = env.step_env(
            jax.tree.map(lambda x, i=i: x[i], start), jnp.int32(1), models.model(i)
        )
        np.testing.assert_allclose(state.obs[i], obs, rtol=1e-6)
    theta_dot = state.obs[:, 3]
    assert len(np.unique(np.round(theta_dot, 6))) == 4  # each lane has its own pole


def test_brax_rejects_float_and_batched_actions():
    adapter = BraxEnv(envs.make("CartPole"))
    state = adapter.reset(jax.random.PRNGKey(0))
    with pytest.raises(TypeError, match="must be integers"):
        adapter.step(state, jnp.float32(1.0))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        adapter.step(state, jnp.zeros(2, jnp.int32))
