"""rejax-config features of the deep agents: double DQN, dueling heads, parallel envs, updates.

Each is a static switch whose default keeps the paper's agent; these tests check each
switch against a hand computation, and the default path against the semantics it had.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of, small_deep

import train
from robust_options import config as cfg
from robust_options import deep, envs
from robust_options.deep import acting, replay
from robust_options.deep.network import QNetwork, head_params, pad_observation

GAMMA = 0.9


def small(**changes) -> deep.DQNConfig:
    """A smaller CartPole-only config with two models per set."""
    base = dict(
        target_update_every=1,
        max_steps=80,
        chunk_steps=40,
        buffer_size=256,
        batch_size=8,
        learning_starts=20,
        exploration_steps=100,
        hidden_size=16,
        gamma=GAMMA,
        num_models=2,
    )
    return small_deep(**{**base, **changes})


def random_batch(trainer: deep.DQN, key: jax.Array, n: int) -> deep.Transition:
    """``n`` CartPole transitions from wide random states under random actions."""
    env, nominal = trainer.envs[0], trainer.nominal(0)
    s = jax.random.uniform(key, (n, 4), minval=-2.0, maxval=2.0) * jnp.array([1, 1, 0.1, 1])
    a = jax.random.randint(jax.random.fold_in(key, 1), (n,), 0, 2)
    step = jax.vmap(lambda s, a: env.step_env(envs.EnvState(s, jnp.int32(0)), a, nominal))
    _, next_state, reward, terminated, _ = step(s, a)
    return deep.Transition(s, a, reward, terminated, next_state.physics)


def _outcome(env, s, a, params):
    """Next state, reward and termination of one step of model ``params``."""
    s_next = env.transition(s, a, params)
    done = env.is_terminal(s_next, params)
    return s_next, env.reward(s_next, done, params), done


def scaled_params(trainer: deep.DQN, seed: int):
    params = jax.jit(trainer.init)(jax.random.key(seed)).params
    return jax.tree.map(lambda w: 3.0 * w, params)  # Q-values with distinct argmaxes


@pytest.mark.parametrize("algo", ["odqn", "rodqn"])
def test_double_dqn_target_equals_a_hand_computation(algo):
    trainer = agent_of(small(algo=algo, double_dqn=True))
    online, target = scaled_params(trainer, 0), scaled_params(trainer, 1)
    batch = random_batch(trainer, jax.random.key(2), 32)
    y = jax.jit(trainer.td_target, static_argnums=1)
    got = np.asarray(y(target, 0, batch, trainer.config.hyperparams(), online))
    q_values = jax.jit(lambda p, s: trainer.q_values(p, 0, pad_observation(s, trainer.input_size)))
    q = lambda p, s: np.asarray(q_values(p, s))
    env = trainer.envs[0]
    outcome = jax.jit(jax.vmap(lambda s, a, p: _outcome(env, s, a, p), in_axes=(None, None, 0)))
    models = trainer.uncertainty[0] if algo == "rodqn" else None
    expected, plain = [], []
    for i in range(32):
        s, a = batch.state[i], batch.action[i]
        if models is None:  # nominal: the stored outcome
            outcomes = [(batch.next_state[i], batch.reward[i], batch.terminated[i])]
        else:  # robust: every model's own outcome, reward and termination
            outcomes = zip(*outcome(s, a, models.params), strict=True)
        backups, maxes = [], []
        for s_next, r, done in outcomes:
            q_t = q(target, s_next[None])[0]
            a_star = int(np.argmax(q(online, s_next[None])[0]))
            alive = 1.0 - float(done)
            backups.append(float(r) + GAMMA * alive * q_t[a_star])
            maxes.append(float(r) + GAMMA * alive * q_t.max())
        expected.append(min(backups))
        plain.append(min(maxes))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)
    assert np.abs(np.asarray(plain) - expected).max() > 1e-2  # the argmaxes do differ


def test_dueling_heads_give_value_plus_advantage_minus_mean_advantage():
    net = QNetwork(num_actions=3, num_heads=2, hidden_size=8, dueling=True)
    obs = jax.random.normal(jax.random.key(0), (5, 6))
    variables = net.init(jax.random.key(1), obs, method=QNetwork.all_heads)
    p = jax.tree.map(np.asarray, variables["params"])
    dense = lambda x, layer: x @ layer["kernel"] + layer["bias"]
    relu = lambda x: np.maximum(x, 0.0)
    trunk = relu(dense(relu(dense(np.asarray(obs), p["trunk_0"])), p["trunk_1"]))
    for head in (0, 1):
        layers = head_params(p, head)
        assert set(layers) == {"hidden", "value", "advantage"}
        x = relu(dense(trunk, layers["hidden"]))
        value, advantage = dense(x, layers["value"]), dense(x, layers["advantage"])
        expected = value + advantage - advantage.mean(axis=-1, keepdims=True)
        got = net.apply(variables, obs, head)
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def four_envs():
    """Four CartPole environments, 40 scan steps (160 env steps), no updates."""
    trainer = agent_of(small(num_envs=4, max_steps=160, chunk_steps=160, learning_starts=999))
    runner, metrics = jax.jit(trainer.run_chunk)(trainer.init(jax.random.key(0)))
    return trainer, runner, metrics


def test_num_envs_stores_every_environments_transition_and_counts_env_steps(four_envs):
    trainer, runner, metrics = four_envs
    assert int(runner.step) == 40 and int(metrics["env_steps"][0]) == 160
    assert int(runner.buffer.size[0]) == 160 and runner.env_state.time.shape == (4,)
    rows = jax.tree.map(lambda x: np.asarray(x[0, :160]), runner.buffer.data)
    step = jax.vmap(lambda s, a: envs.cartpole.transition(s, a, trainer.nominal(0)))
    np.testing.assert_allclose(step(rows.state, rows.action), rows.next_state, atol=1e-6)
    # rows are (scan step, env) in order: env j's next row continues its episode or resets
    by_env = jax.tree.map(lambda x: x.reshape(40, 4, *x.shape[1:]), rows)
    follows = np.all(by_env.state[1:] == by_env.next_state[:-1], axis=-1)
    np.testing.assert_array_equal(follows, ~by_env.terminated[:-1])
    assert len(np.unique(by_env.state[0], axis=0)) == 4  # distinct resets per env
    assert int(metrics["episodes"][0]) == int(rows.terminated.sum()) > 4
    np.testing.assert_allclose(
        metrics["epsilon"], trainer.epsilon(jnp.int32(160), trainer.config.hyperparams())
    )


def test_replay_extend_writes_consecutive_rows_and_wraps():
    buf = replay.init(jnp.int32(0), num_tasks=2, capacity=6)
    for i in range(2):
        items = jnp.arange(8).reshape(2, 4) + 10 * i
        buf = replay.extend(buf, items, jnp.array([True, i == 0]))
    np.testing.assert_array_equal(buf.data[0], [12, 13, 2, 3, 10, 11])  # wrapped at row 6
    np.testing.assert_array_equal(buf.data[1], [4, 5, 6, 7, 0, 0])
    np.testing.assert_array_equal(buf.position, [2, 4])
    np.testing.assert_array_equal(buf.size, [6, 4])


def test_one_env_keeps_the_single_env_key_stream():
    """With ``num_envs=1`` a step draws its action and env step from the keys it always did."""
    trainer = agent_of(small(epsilon_start=0.5, epsilon_end=0.5))
    runner, keys = jax.jit(trainer.init)(jax.random.key(3)), jax.random.split(jax.random.key(4), 16)
    collect = jax.vmap(functools.partial(acting.collect, trainer), in_axes=(None, 0, None))
    collected = jax.jit(collect)(runner, keys, jnp.array([True]))
    state, nominal = jax.tree.map(lambda x: x[0], runner.env_state), trainer.nominal(0)
    obs = trainer.observe(0, state.physics, nominal)

    def by_hand(key):  # the keys of the single-environment loop: fold_in(key, task)
        act_key, env_key, _ = jax.random.split(key, 3)
        eps = jnp.float32(0.5)
        action = trainer.act(runner.params, 0, obs, jax.random.fold_in(act_key, 0), eps)
        step = trainer.envs[0].step(jax.random.fold_in(env_key, 0), state, action, nominal)
        return action, step[1].physics

    actions, physics = jax.jit(jax.vmap(by_hand))(keys)
    assert len(np.unique(actions)) == 2  # epsilon 0.5: both actions occur
    np.testing.assert_array_equal(collected.buffer.data.action[:, 0, 0], actions)
    np.testing.assert_allclose(collected.env_state.physics[:, 0], physics, atol=1e-6)


def test_updates_per_step_updates_that_often_and_one_is_a_plain_update():
    config = small(updates_per_step=3, num_envs=2, anneal_lr=True, max_steps=40)
    trainer = deep.make_train(config, config.uncertainty_sets())
    runner = jax.jit(trainer.train)(jax.random.key(0))[0]
    due = 40 // 2 - 20 // 2 + 1  # scan steps with steps * num_envs >= learning_starts
    assert int(runner.updates) == 3 * due
    schedule = deep.learning_rate(trainer.config, trainer.config.learning_rate)
    assert float(schedule(3 * due - 1)) > 0 and float(schedule(3 * due)) == 0  # anneals to 0

    one = agent_of(small())
    runner, key = jax.jit(one.init)(jax.random.key(1)), jax.random.key(2)
    items = jax.tree.map(lambda x: x[None], random_batch(one, jax.random.key(3), 32))
    runner = runner.replace(buffer=replay.extend(runner.buffer, items, jnp.array([True])))
    learned, loss = jax.jit(one.learn)(runner, key)
    batch = replay.sample(runner.buffer, key, 8)
    update = jax.jit(one.update)
    args = (runner.params, runner.target_params, runner.opt_state, batch, runner.hyperparams)
    params, _, expected = update(*args)
    np.testing.assert_allclose(loss, expected, rtol=1e-6)
    close = lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    jax.tree.map(close, learned.params, params)


def test_defaults_keep_the_paper_agent():
    config = deep.DQNConfig()
    assert (config.num_envs, config.updates_per_step) == (1, 1)
    assert not config.double_dqn and not config.dueling
    trainer = deep.make_train(config, config.uncertainty_sets())
    runner = jax.jit(trainer.init)(jax.random.key(0))
    assert set(runner.params["params"]["heads"]) == {"hidden", "q"}
    assert runner.env_state.time.shape == (2,)  # one environment per task, as before


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": 3, "chunk_steps": 40}, "chunk_steps"),
        ({"num_envs": 40, "return_window": 20}, "num_envs"),
        ({"updates_per_step": 0}, "updates_per_step"),
        ({"dueling": "yes"}, "dueling"),
        ({"double_dqn": 1}, "double_dqn"),
    ],
)
def test_bad_feature_values_fail_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"^{field} must be .*got"):
        small(**changes)


def test_the_cli_has_the_feature_flags():
    flags = ["--num-envs", "10", "--updates-per-step", "5", "--double-dqn", "--dueling"]
    args, family = train.parse_args(["--algo", "dqn", *flags])
    overrides = cfg.overrides_from(args, family.config_cls)
    assert overrides == {
        "algo": "dqn",
        "num_envs": 10,
        "updates_per_step": 5,
        "double_dqn": True,
        "dueling": True,
    }
