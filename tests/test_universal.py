"""The universal reference: ``Q(s, a, omega)`` over the set, acting at the true ``omega``
of the model it is in (privileged information), in training and in evaluation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of, random_batch, scaled_params, small_deep

from robust_options import envs, nature
from robust_options.algorithm import told
from robust_options.envs import sets as model_sets
from robust_options.evaluate import evaluate_grid
from robust_options.qlearning import acting, update
from robust_options.qlearning.replay import ToldTransition

BOX = "CartPole:length=0.5~5,masspole=0.05~0.5"


def widened(params, extra):
    """Option-DQN's ``params`` with ``extra`` rows (the omega inputs) under the first kernel."""
    trunk = params["params"]["trunk_0"]
    kernel = jnp.concatenate([trunk["kernel"], extra])
    return {"params": {**params["params"], "trunk_0": {**trunk, "kernel": kernel}}}


def test_a_universal_agent_on_a_one_point_set_takes_option_dqns_update():
    one = [model_sets.from_values(envs.CartPoleParams(), length=[0.5])]
    universal = agent_of(small_deep(algo="universal", gamma=0.9), one)
    odqn = agent_of(small_deep(algo="odqn", gamma=0.9), one)
    assert universal.agent.omega_size == 1  # the one value scales to omega = 0
    extra = jax.random.normal(jax.random.key(5), (1, 32))
    params, target = scaled_params(odqn, 0), scaled_params(odqn, 1)
    plain = jax.tree.map(lambda x: x[None], random_batch(odqn, jax.random.key(3), 16))
    told = ToldTransition(**vars(plain), omega=jnp.zeros((1, 16, 1)))  # acted at omega = 0
    hp = odqn.config.hyperparams()

    def updated(run, params, target, batch):
        opt_state = update.make_optimizer(run.config, hp).init(params)
        step = lambda: update.update(run.agent, params, target, opt_state, batch, hp)
        return jax.jit(step)()

    expected, _, expected_loss = updated(odqn, params, target, plain)
    got, _, loss = updated(universal, widened(params, extra), widened(target, 3 * extra), told)
    np.testing.assert_allclose(loss, expected_loss, rtol=1e-6)
    kernel = got["params"]["trunk_0"]["kernel"]
    np.testing.assert_array_equal(kernel[4:], extra)  # omega = 0: no gradient reaches them
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a, b, rtol=0, atol=1e-6),
        widened(expected, extra),
        got,
    )


def steering(obs, length):
    """A CartPole rule whose push depends on the pole length it is told."""
    return (obs[3] > 0.3 * (length - 2.0)).astype(jnp.int32)


@pytest.mark.parametrize("lanes", [None, 3])
def test_a_privileged_policy_is_evaluated_in_each_settings_own_params(lanes):
    env = envs.make("CartPole")
    grid = model_sets.from_values(envs.CartPoleParams(), length=[0.5, 2.0, 5.0]).params
    rule = steering
    privileged = told(lambda key, obs, params: rule(obs, params.length))
    key = jax.random.key(0)
    returns, _ = evaluate_grid(env, privileged, grid, key, 6, lanes=lanes)
    for i, length in enumerate([0.5, 2.0, 5.0]):
        one = jax.tree.map(lambda x, i=i: x[i : i + 1], grid)
        fixed = lambda key, obs, length=length: rule(obs, length)
        np.testing.assert_array_equal(returns[i], evaluate_grid(env, fixed, one, key, 6)[0][0])
    wrong = lambda key, obs: rule(obs, 0.5)  # told the nominal length everywhere
    assert np.ptp(returns) > 100
    assert not np.array_equal(returns, evaluate_grid(env, wrong, grid, key, 6, lanes=lanes)[0])


def test_the_universal_agent_acts_greedily_at_its_own_environments_omega():
    greedy = dict(epsilon_start=0.0, epsilon_end=0.0)
    run = agent_of(small_deep(algo="universal", uncertainty=(BOX,), num_envs=10, **greedy))
    agent = run.agent
    runner = jax.jit(run.init)(jax.random.key(0)).replace(params=scaled_params(run, 2))
    after = jax.jit(lambda r, k: acting.collect(agent, r, k, jnp.ones((1,), bool)))(
        runner, jax.random.key(1)
    )
    # By hand: every environment acts at its uniform draw from the box (index DRAWN), whose
    # unit coordinates are its omega, the box's fields scaled to [0, 1]; CartPole observes
    # its state; the network's only head is task 0's.
    assert (np.asarray(runner.nature[0].index) == nature.DRAWN).all()
    s, omega = runner.env_state.physics, runner.nature[0].unit
    lengths, masspoles = 0.5 + 4.5 * omega[:, 0], 0.05 + 0.45 * omega[:, 1]
    q_told = agent.network.apply(runner.params, jnp.concatenate([s, omega], -1), 0)
    actions = after.buffer.data.action[0, :10]
    np.testing.assert_array_equal(actions, jnp.argmax(q_told, -1))
    stored = after.buffer.data.omega[0, :10]  # each transition told its own omega
    np.testing.assert_allclose(stored, omega, rtol=1e-5, atol=1e-6)
    for j in range(10):  # ... the omega of the model it stepped in
        model = envs.CartPoleParams(length=float(lengths[j]), masspole=float(masspoles[j]))
        s_next = envs.cartpole.transition(s[j], actions[j], model)
        np.testing.assert_allclose(after.buffer.data.next_state[0, j], s_next, rtol=1e-5, atol=1e-6)
    nominal = jnp.broadcast_to(jnp.array([0.0, (0.1 - 0.05) / 0.45]), (10, 2))  # 0.5 m, 0.1 kg
    q_nominal = agent.network.apply(runner.params, jnp.concatenate([s, nominal], -1), 0)
    assert np.any(actions != jnp.argmax(q_nominal, -1))  # the omega it is told matters


def test_a_privileged_agent_asked_without_its_model_says_so():
    run = agent_of(small_deep(algo="universal", uncertainty=(BOX,)))
    agent, params = run.agent, jax.jit(run.init)(jax.random.key(0)).params
    with pytest.raises(ValueError, match="universal acts on the model it is in"):
        agent.policy_q(params, 0, jnp.zeros((agent.input_size,)))
