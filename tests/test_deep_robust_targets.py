"""The softer robust targets and the episode-static agent, against brute force and limits.

Brute force: step every model of the set from each replayed physical state with the
environment's own ``step_env``, back each outcome up in numpy, and reduce by hand.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of

from robust_options import envs, qlearning
from robust_options.envs import sets as model_sets
from robust_options.qlearning import targets, update

GAMMA = 0.9
TASKS = ("CartPole", "Acrobot")


def config(algo, **changes):
    base = dict(hidden_size=32, gamma=GAMMA, num_models=4, batch_size=16, buffer_size=64)
    return qlearning.DQNConfig(algo=algo, **{**base, **changes})


def params_of(agent, seed):
    params = jax.jit(agent.init)(jax.random.key(seed)).params
    return jax.tree.map(lambda w: 3.0 * w, params)  # larger weights: Q-values of varied sign


def transitions(agent, task, key, n=12):
    """``n`` stored transitions of ``task`` from widened initial states, random actions."""
    env, nominal = agent.agent.envs[task], agent.agent.nominal(task)
    keys = jax.random.split(key, n)
    s = jax.vmap(lambda k: 8.0 * env.sample_initial(k, nominal))(keys)
    a = jax.random.randint(jax.random.fold_in(key, 1), (n,), 0, 2)
    s_next = jax.vmap(lambda s, a: env.transition(s, a, nominal))(s, a)
    done = jax.vmap(lambda x: env.is_terminal(x, nominal))(s_next)
    r = jax.vmap(lambda x, d: env.reward(x, d, nominal))(s_next, done)
    return qlearning.Transition(s, a, r, done, s_next)


def brute_backups(agent, params, task, batch, omega_of=None):
    """``(B, K)``: ``r_p + gamma (1 - d_p) max_a Q(obs_p [, omega_p], a)`` for every model."""
    env, models = agent.agent.envs[task], agent.agent.uncertainty[task]
    step = jax.jit(env.step_env)
    q = jax.jit(lambda x: agent.agent.q_values(params, task, x))
    out = np.zeros((batch.action.shape[0], len(models)))
    for i in range(batch.action.shape[0]):
        state = envs.EnvState(batch.state[i], jnp.int32(0))
        for m in range(len(models)):
            obs, _, reward, terminated, _ = step(state, batch.action[i], models.model(m))
            x = jnp.pad(obs, (0, 6 - obs.shape[0]))
            if omega_of is not None:
                x = jnp.concatenate([x, omega_of(m)])
            out[i, m] = float(reward) + GAMMA * (1 - float(terminated)) * float(np.max(q(x)))
    return out


def brute_nominal(agent, params, task, batch):
    q = jax.jit(
        lambda s: agent.agent.q_values(
            params, task, agent.agent.observe(task, s, agent.agent.nominal(task))
        )
    )
    alive = 1.0 - np.asarray(batch.terminated, np.float64)
    return np.asarray(batch.reward) + GAMMA * alive * np.max(np.asarray(q(batch.next_state)), -1)


def target(agent, params, task, batch, online=None, hp=None, drawn=None):
    hp = agent.config.hyperparams() if hp is None else hp
    online = params if online is None else online
    fn = jax.jit(functools.partial(targets.td_target, agent.agent), static_argnums=1)
    return np.asarray(fn(params, task, batch, hp, online, drawn))


@pytest.mark.parametrize("task", [0, 1])
def test_cvar_target_is_brute_force_cvar_and_its_limits_are_min_and_mean(task):
    agent = agent_of(config("rodqn-cvar"))
    params = params_of(agent, task)
    batch = transitions(agent, task, jax.random.key(task))
    backups = np.sort(brute_backups(agent, params, task, batch), axis=1)
    k = backups.shape[1]
    for alpha in (1.0 / k, 0.5, 1.0):
        hp = agent.config.hyperparams().replace(cvar_alpha=jnp.float32(alpha))
        expected = backups[:, : int(np.ceil(alpha * k - 1e-4))].mean(axis=1)
        np.testing.assert_allclose(target(agent, params, task, batch, hp=hp), expected, 1e-5, 1e-4)
    hp = agent.config.hyperparams()
    as_min = hp.replace(cvar_alpha=jnp.float32(1.0 / k))
    rodqn, soft = agent_of(config("rodqn")), agent_of(config("soft-robust"))
    np.testing.assert_allclose(
        target(agent, params, task, batch, hp=as_min), target(rodqn, params, task, batch), 1e-5
    )
    as_mean = hp.replace(cvar_alpha=jnp.float32(1.0))
    np.testing.assert_allclose(
        target(agent, params, task, batch, hp=as_mean), target(soft, params, task, batch), 1e-5
    )


@pytest.mark.parametrize("task", [0, 1])
def test_contamination_target_interpolates_the_nominal_and_the_worst_backup(task):
    agent = agent_of(config("rodqn-eps"))
    params = params_of(agent, 10 + task)
    batch = transitions(agent, task, jax.random.key(20 + task))
    worst = brute_backups(agent, params, task, batch).min(axis=1)
    nominal = brute_nominal(agent, params, task, batch)
    hp = agent.config.hyperparams()
    for eps in (0.0, 0.3, 1.0):
        got = target(agent, params, task, batch, hp=hp.replace(contamination=jnp.float32(eps)))
        np.testing.assert_allclose(got, (1 - eps) * nominal + eps * worst, 1e-5, 1e-4)
    odqn, rodqn = agent_of(config("odqn")), agent_of(config("rodqn"))
    at = lambda eps: target(agent, params, task, batch, hp=hp.replace(contamination=eps))
    np.testing.assert_allclose(at(jnp.float32(0.0)), target(odqn, params, task, batch), 1e-5, 1e-5)
    np.testing.assert_allclose(at(jnp.float32(1.0)), target(rodqn, params, task, batch), 1e-5, 1e-5)


@pytest.mark.parametrize("task", [0, 1])
def test_double_estimator_values_the_model_the_online_network_finds_worst(task):
    agent = agent_of(config("rodqn-double"))
    online, target_params = params_of(agent, 30 + task), params_of(agent, 40 + task)
    batch = transitions(agent, task, jax.random.key(50 + task))
    by_online = brute_backups(agent, online, task, batch)
    by_target = brute_backups(agent, target_params, task, batch)
    expected = by_target[np.arange(len(by_target)), by_online.argmin(axis=1)]
    got = target(agent, target_params, task, batch, online=online)
    np.testing.assert_allclose(got, expected, 1e-5, 1e-4)
    assert np.abs(expected - by_target.min(axis=1)).max() > 1e-3  # the choice matters here
    rodqn = agent_of(config("rodqn"))  # identical networks: the plain min
    np.testing.assert_allclose(
        target(agent, online, task, batch, online=online),
        target(rodqn, online, task, batch),
        1e-5,
        1e-4,
    )


def static_agent(sets=None, **changes):
    cfg = config("static-robust", **changes)
    return agent_of(cfg, sets)


@pytest.mark.parametrize("task", [0, 1])
def test_episode_static_target_backs_up_each_transition_in_its_drawn_model(task):
    agent = static_agent()
    params = params_of(agent, 60 + task)
    batch = transitions(agent, task, jax.random.key(70 + task))
    models = agent.agent.uncertainty[task]
    drawn = jax.random.randint(jax.random.key(5), (batch.action.shape[0],), 0, len(models))
    field = next(iter(models.values))
    values = models.values[field]
    omega_of = lambda m: jnp.array([(values[m] - values.min()) / np.ptp(values)], jnp.float32)
    backups = brute_backups(agent, params, task, batch, omega_of)
    expected = backups[np.arange(len(backups)), np.asarray(drawn)]
    np.testing.assert_allclose(
        target(agent, params, task, batch, drawn=drawn), expected, 1e-5, 1e-4
    )


def test_episode_static_target_on_a_one_model_set_is_option_dqns():
    sets = (
        model_sets.from_values(envs.CartPoleParams(), length=[0.5]),
        model_sets.from_values(envs.AcrobotParams(), link_mass_1=[1.0]),
    )
    agent, odqn = static_agent(sets, num_models=1), agent_of(config("odqn", num_models=1), sets)
    static_params = params_of(agent, 80)
    # omega is 0 on a one-model set: Option-DQN's network on the same weights, the omega
    # input's weights aside.
    trunk = static_params["params"]["trunk_0"]
    odqn_params = jax.tree.map(lambda x: x, static_params)
    odqn_params["params"]["trunk_0"] = {**trunk, "kernel": trunk["kernel"][:6]}
    for task in (0, 1):
        batch = transitions(agent, task, jax.random.key(90 + task))
        drawn = jnp.zeros(batch.action.shape[0], jnp.int32)
        got = target(agent, static_params, task, batch, drawn=drawn)
        np.testing.assert_allclose(got, target(odqn, odqn_params, task, batch), 1e-5, 1e-4)


def test_episode_static_agent_acts_on_the_worst_models_q_values():
    agent = static_agent()
    params = params_of(agent, 99)
    obs = agent.agent.observe(
        1, transitions(agent, 1, jax.random.key(3), 5).state, agent.agent.nominal(1)
    )
    got = np.asarray(agent.agent.policy_q(params, 1, obs))
    omegas = agent.agent.omega(1, agent.agent.uncertainty[1].params)
    per_model = [
        np.asarray(
            agent.agent.q_values(params, 1, jnp.concatenate([obs, jnp.broadcast_to(w, (5, 1))], -1))
        )
        for w in omegas
    ]
    np.testing.assert_allclose(got, np.min(per_model, axis=0), rtol=1e-6)
    assert not np.allclose(per_model[0], per_model[-1])  # the models do disagree


def test_the_per_model_update_needs_a_key_and_trains_end_to_end():
    agent = static_agent(tasks=("CartPole",), max_steps=60, chunk_steps=30, learning_starts=20)
    state, metrics = jax.jit(agent.train)(jax.random.key(0))
    assert int(state.updates) == 41 and bool(np.all(np.isfinite(metrics["loss"])))
    runner = jax.jit(agent.init)(jax.random.key(1))
    batch = jax.tree.map(lambda x: x[None], transitions(agent, 0, jax.random.key(2), 4))
    with pytest.raises(ValueError, match="needs a key"):
        update.update(
            agent.agent,
            runner.params,
            runner.target_params,
            runner.opt_state,
            batch,
            runner.hyperparams,
        )


def test_the_per_step_adversary_steps_the_model_that_minimises_the_agents_backup():
    agent = agent_of(config("odqn-adversary", tasks=("Acrobot",)))
    runner = jax.jit(agent.init)(jax.random.key(4))
    params = params_of(agent, 5)
    runner = runner.replace(params=params)
    state = jax.tree.map(lambda x: x[0], runner.env_state)
    state = state.replace(physics=jnp.array([0.3, -0.2, 2.0, -3.0], jnp.float32))
    act_key = jax.random.key(6)
    step = jax.jit(
        lambda: qlearning.acting.env_step(
            agent.agent, 0, params, jnp.float32(0.0), state, agent.agent.nominal(0), act_key, GAMMA
        )
    )
    item = step()[0]
    batch = qlearning.Transition(state.physics[None], item.action[None], None, None, None)
    backups = brute_backups(agent, params, 0, batch)[0]
    worst = agent.agent.uncertainty[0].model(int(np.argmin(backups)))
    np.testing.assert_allclose(
        item.next_state,
        agent.agent.envs[0].transition(state.physics, item.action, worst),
        rtol=1e-6,
    )
    assert int(item.action) in (0, 1) and np.ptp(backups) > 1e-3


@pytest.mark.parametrize("task, bounds", [(0, (0.0, 10.0)), (1, (-10.0, 0.0))])
def test_bounded_targets_clip_to_the_tasks_possible_values(task, bounds):
    plain, bounded = agent_of(config("rodqn")), agent_of(config("rodqn", bounded_targets=True))
    params = jax.tree.map(lambda w: 4.0 * w, params_of(plain, 7))  # values past the bounds
    batch = transitions(plain, task, jax.random.key(8), 32)
    y = target(plain, params, task, batch)
    assert (y < bounds[0]).any() or (y > bounds[1]).any()  # 1 / (1 - 0.9) = 10
    np.testing.assert_allclose(target(bounded, params, task, batch), np.clip(y, *bounds), 1e-6)


def test_the_even_set_spans_the_papers_range_with_the_nominal_first():
    lengths = model_sets.even_set("CartPole", 4).values["length"]
    np.testing.assert_allclose(lengths, [0.5, 2.0, 3.5, 5.0])
    masses = model_sets.even_set("Acrobot", 3, envs.AcrobotParams(link_mass_1=2.5)).values
    np.testing.assert_allclose(masses["link_mass_1"], [2.5, 1.0, 3.0, 5.0])
    assert qlearning.DQNConfig(uncertainty_kind="even").uncertainty_sets()[1].num_models == 5
    with pytest.raises(ValueError, match="uncertainty_kind"):
        qlearning.DQNConfig(uncertainty_kind="wide")
