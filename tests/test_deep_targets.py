"""The deep agents' TD targets: nominal, robust, soft-robust and double, against brute force."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import (
    GAMMA,
    agent_of,
    random_batch,
    random_transitions,
    scaled_params,
    small_deep,
    small_two_models,
    two_task_trainer,
)

from robust_options import envs, qlearning
from robust_options.envs import sets as model_sets
from robust_options.qlearning import targets
from robust_options.qlearning.network import pad_observation


def disputed_transitions(env, nominal, models, key, n):
    """``n`` transitions after which some models terminate and others do not.

    (Acrobot only: CartPole's Euler step moves the angle and position by the *old*
    velocities, so whether a step terminates does not depend on the pole length.)
    """
    pool = random_transitions(env, nominal, key, 4096)

    def ends(params):
        return jax.vmap(lambda s, a: env.is_terminal(env.transition(s, a, params), params))(
            pool.state, pool.action
        )

    per_model = jax.vmap(ends)(models)
    rows = np.flatnonzero(np.asarray(per_model.any(0) & ~per_model.all(0)))[:n]
    assert len(rows) == n
    return jax.tree.map(lambda x: x[rows], pool)


def brute_force_backups(trainer, target_params, task, batch, observed):
    """Per transition and model: step that model with ``env.step_env``, back up in numpy."""
    env, models = trainer.agent.envs[task], trainer.agent.uncertainty[task]
    step = jax.jit(env.step_env)
    q = jax.jit(lambda obs: trainer.agent.q_values(target_params, task, pad_observation(obs, 6)))
    backups = np.zeros((batch.action.shape[0], len(models)))
    terminations = np.zeros_like(backups, dtype=bool)
    for i in range(batch.action.shape[0]):
        state = envs.EnvState(batch.state[i], jnp.int32(0))
        for m in range(len(models)):
            obs, _, reward, terminated, _ = step(state, batch.action[i], models.model(m))
            if observed:
                reward, terminated = batch.reward[i], batch.terminated[i]
            bootstrap = float(np.max(q(obs)))
            backups[i, m] = float(reward) + GAMMA * (1.0 - float(terminated)) * bootstrap
            terminations[i, m] = bool(terminated)
    return backups, terminations


@pytest.mark.parametrize(
    "algo, observed", [("rodqn", False), ("soft-robust", False), ("rodqn", True)]
)
def test_robust_target_equals_brute_force_stepping_of_every_model(algo, observed):
    trainer = two_task_trainer(algo, nominal_reward_termination=observed)
    target_params = scaled_params(trainer, 1)
    reduce = np.min if algo == "rodqn" else np.mean
    for task, env in enumerate(trainer.agent.envs):
        nominal, models = trainer.agent.nominal(task), trainer.agent.uncertainty[task].params
        batch = random_transitions(env, nominal, jax.random.key(task), 8)
        if env.name == "Acrobot":
            disputed = disputed_transitions(env, nominal, models, jax.random.key(7), 4)
            batch = jax.tree.map(lambda *x: jnp.concatenate(x), batch, disputed)
        hp = trainer.config.hyperparams()
        got = jax.jit(functools.partial(targets.td_target, trainer.agent), static_argnums=1)(
            target_params, task, batch, hp, None
        )
        backups, terminations = brute_force_backups(trainer, target_params, task, batch, observed)
        np.testing.assert_allclose(got, reduce(backups, axis=1), rtol=1e-5, atol=1e-4)
        # The batch exercises termination, its per-model variant and the reduction.
        ended = terminations.any(axis=1)
        assert ended.any() and not ended.all()
        assert (terminations.all(axis=1) != ended).any() == (env.name == "Acrobot" and not observed)
        assert (np.ptp(backups, axis=1) > 1e-2).mean() > 0.5


def test_a_set_holding_only_the_nominal_model_gives_the_option_dqn_target():
    sets = (
        model_sets.from_values(envs.CartPoleParams(), length=[0.5]),
        model_sets.from_values(envs.AcrobotParams(), link_mass_1=[1.0]),
    )
    config = dict(gamma=GAMMA, num_models=1)
    robust = qlearning.make_dqn(qlearning.DQNConfig(algo="rodqn", **config), sets)
    nominal = qlearning.make_dqn(qlearning.DQNConfig(algo="odqn", **config), sets)
    target_params = scaled_params(nominal, 2)
    target_of = lambda run: jax.jit(
        functools.partial(targets.td_target, run.agent), static_argnums=1
    )
    for task, env in enumerate(nominal.agent.envs):
        batch = random_transitions(env, nominal.agent.nominal(task), jax.random.key(10 + task), 64)
        hp = nominal.config.hyperparams()
        y_robust = target_of(robust)(target_params, task, batch, hp, None)
        y_nominal = target_of(nominal)(target_params, task, batch, hp, None)
        # Equal up to float32 rounding: the robust path recomputes s' = transition(s, a, p)
        # inside a vmap, which XLA may fuse differently from the stored next observation.
        np.testing.assert_allclose(y_robust, y_nominal, rtol=1e-5, atol=1e-4)
        assert np.ptp(np.asarray(y_nominal)) > 1.0  # not trivially equal


def _outcome(env, s, a, params):
    """Next state, reward and termination of one step of model ``params``."""
    s_next = env.transition(s, a, params)
    done = env.is_terminal(s_next, params)
    return s_next, env.reward(s_next, done, params), done


@pytest.mark.parametrize("algo", ["odqn", "rodqn"])
def test_double_dqn_target_equals_a_hand_computation(algo):
    trainer = agent_of(small_two_models(algo=algo, double_dqn=True))
    online, target = scaled_params(trainer, 0), scaled_params(trainer, 1)
    batch = random_batch(trainer, jax.random.key(2), 32)
    y = jax.jit(functools.partial(targets.td_target, trainer.agent), static_argnums=1)
    got = np.asarray(y(target, 0, batch, trainer.config.hyperparams(), online))
    q_values = jax.jit(
        lambda p, s: trainer.agent.q_values(p, 0, pad_observation(s, trainer.agent.input_size))
    )
    q = lambda p, s: np.asarray(q_values(p, s))
    env = trainer.agent.envs[0]
    outcome = jax.jit(jax.vmap(lambda s, a, p: _outcome(env, s, a, p), in_axes=(None, None, 0)))
    models = trainer.agent.uncertainty[0] if algo == "rodqn" else None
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


@pytest.fixture(scope="module")
def truncating_run():
    """Twelve random steps of CartPole with a 5-step time limit, no updates."""
    nominal = envs.CartPoleParams(max_steps_in_episode=5)
    sets = (model_sets.paper_set("CartPole", 0, nominal=nominal),)
    trainer = qlearning.make_dqn(
        small_deep(algo="rodqn", gamma=GAMMA, max_steps=12, chunk_steps=12, learning_starts=99),
        sets,
    )
    runner, metrics = jax.jit(trainer.run_chunk)(trainer.init(jax.random.key(0)))
    return trainer, runner, metrics


def test_truncation_is_stored_and_bootstrapped_as_non_terminal(truncating_run):
    trainer, runner, metrics = truncating_run
    rows = jax.tree.map(lambda x: np.asarray(x[0, :12]), runner.buffer.data)
    assert int(metrics["episodes"][0]) == 2 and int(runner.env_state.time[0]) == 2
    assert not rows.terminated.any()  # two time limits, no pole fell
    for last in (4, 9):  # the truncated steps keep their real outcome, not the reset state
        expected = envs.cartpole.transition(
            rows.state[last], rows.action[last], trainer.agent.nominal(0)
        )
        np.testing.assert_allclose(rows.next_state[last], expected, rtol=1e-6)
        assert np.abs(rows.state[last + 1] - rows.next_state[last]).max() > 1e-3
        assert np.abs(rows.state[last + 1]).max() <= 0.05  # the next row starts from a reset
    batch = jax.tree.map(lambda x: jnp.asarray(x[[4, 9]]), rows)
    nominal = qlearning.make_dqn(small_deep(algo="odqn", gamma=GAMMA), trainer.agent.uncertainty)
    target_params = scaled_params(nominal, 0)
    q_next = nominal.agent.q_values(
        target_params, 0, pad_observation(batch.next_state, nominal.agent.input_size)
    )
    bootstrap = 1.0 + GAMMA * np.max(np.asarray(q_next), axis=1)
    assert np.all(np.abs(bootstrap - 1.0) > 0.1)
    hp = nominal.config.hyperparams()
    y = targets.td_target(nominal.agent, target_params, 0, batch, hp, target_params)
    np.testing.assert_allclose(y, bootstrap, rtol=1e-6)  # bootstrapped through the time limit
    ended = batch.replace(terminated=jnp.ones(2, bool))  # a real termination: no bootstrap
    np.testing.assert_array_equal(
        targets.td_target(nominal.agent, target_params, 0, ended, hp, target_params), [1.0, 1.0]
    )
