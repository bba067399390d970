"""DQN / Option-DQN / RO-DQN: targets against brute force, heads, truncation, seeds, runs."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of, small_deep

from robust_options import deep, envs
from robust_options.deep.network import head_params, pad_observation
from robust_options.envs import uncertainty
from robust_options.evaluate import evaluate_grid

GAMMA = 0.9  # far from 1, so a dropped or spurious bootstrap changes the target a lot


small = small_deep


def random_states(env, key, n):
    """``n`` physical states of ``env`` far from the reset distribution."""
    if env.name == "CartPole":  # near the thresholds, so some steps terminate
        low, high = jnp.array([-2.6, -2.0, -0.24, -2.0]), jnp.array([2.6, 2.0, 0.24, 2.0])
    else:  # every angle, so some steps reach the goal height
        low, high = jnp.array([-np.pi, -np.pi, -3.0, -3.0]), jnp.array([np.pi, np.pi, 3.0, 3.0])
    return jax.random.uniform(key, (n, 4), minval=low, maxval=high)


def transitions_from(env, nominal, s, key):
    """The nominal model's transitions from states ``s`` under random actions."""
    a = jax.random.randint(key, s.shape[:1], 0, env.num_actions(nominal))
    step = jax.vmap(lambda s, a: env.step_env(envs.EnvState(s, jnp.int32(0)), a, nominal))
    _, next_state, reward, terminated, _ = step(s, a)
    return deep.Transition(s, a, reward, terminated, next_state.physics)


def random_transitions(env, nominal, key, n):
    return transitions_from(env, nominal, random_states(env, key, n), jax.random.fold_in(key, 1))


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


@functools.cache
def two_task_trainer(algo: str, **changes) -> deep.DQN:
    return agent_of(deep.DQNConfig(algo=algo, gamma=GAMMA, **changes))


def random_params(trainer, seed):
    params = jax.jit(trainer.init)(jax.random.key(seed)).params
    return jax.tree.map(lambda w: 3.0 * w, params)  # larger weights: Q-values of varied sign


def brute_force_backups(trainer, target_params, task, batch, observed):
    """Per transition and model: step that model with ``env.step_env``, back up in numpy."""
    env, models = trainer.envs[task], trainer.uncertainty[task]
    step = jax.jit(env.step_env)
    q = jax.jit(lambda obs: trainer.q_values(target_params, task, pad_observation(obs, 6)))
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
    target_params = random_params(trainer, 1)
    reduce = np.min if algo == "rodqn" else np.mean
    for task, env in enumerate(trainer.envs):
        nominal, models = trainer.nominal(task), trainer.uncertainty[task].params
        batch = random_transitions(env, nominal, jax.random.key(task), 8)
        if env.name == "Acrobot":
            disputed = disputed_transitions(env, nominal, models, jax.random.key(7), 4)
            batch = jax.tree.map(lambda *x: jnp.concatenate(x), batch, disputed)
        hp = trainer.config.hyperparams()
        got = jax.jit(trainer.td_target, static_argnums=1)(target_params, task, batch, hp, None)
        backups, terminations = brute_force_backups(trainer, target_params, task, batch, observed)
        np.testing.assert_allclose(got, reduce(backups, axis=1), rtol=1e-5, atol=1e-4)
        # The batch exercises termination, its per-model variant and the reduction.
        ended = terminations.any(axis=1)
        assert ended.any() and not ended.all()
        assert (terminations.all(axis=1) != ended).any() == (env.name == "Acrobot" and not observed)
        assert (np.ptp(backups, axis=1) > 1e-2).mean() > 0.5


def test_a_set_holding_only_the_nominal_model_gives_the_option_dqn_target():
    sets = (
        uncertainty.from_values(envs.CartPoleParams(), length=[0.5]),
        uncertainty.from_values(envs.AcrobotParams(), link_mass_1=[1.0]),
    )
    config = dict(gamma=GAMMA, num_models=1)
    robust = deep.make_train(deep.DQNConfig(algo="rodqn", **config), sets)
    nominal = deep.make_train(deep.DQNConfig(algo="odqn", **config), sets)
    target_params = random_params(nominal, 2)
    for task, env in enumerate(nominal.envs):
        batch = random_transitions(env, nominal.nominal(task), jax.random.key(10 + task), 64)
        hp = nominal.config.hyperparams()
        y_robust = jax.jit(robust.td_target, static_argnums=1)(target_params, task, batch, hp, None)
        y_nominal = jax.jit(nominal.td_target, static_argnums=1)(
            target_params, task, batch, hp, None
        )
        # Equal up to float32 rounding: the robust path recomputes s' = transition(s, a, p)
        # inside a vmap, which XLA may fuse differently from the stored next observation.
        np.testing.assert_allclose(y_robust, y_nominal, rtol=1e-5, atol=1e-4)
        assert np.ptp(np.asarray(y_nominal)) > 1.0  # not trivially equal


def assert_trees_equal(a, b):
    jax.tree.map(np.testing.assert_array_equal, a, b)


def head_leaves(params, head):
    return jax.tree.leaves(head_params(params["params"], head))


def test_a_cartpole_only_batch_leaves_the_acrobot_head_unchanged():
    trainer = two_task_trainer("odqn")
    runner = jax.jit(trainer.init)(jax.random.key(0))
    batch = random_transitions(trainer.envs[0], trainer.nominal(0), jax.random.key(3), 32)
    hp = trainer.config.hyperparams()
    target = trainer.td_target(runner.target_params, 0, batch, hp, runner.params)
    loss = jax.grad(trainer.task_loss)
    grads = jax.jit(loss, static_argnums=1)(runner.params, 0, batch, target, hp)
    assert all(np.all(g == 0) for g in head_leaves(grads, 1))
    assert all(np.any(g != 0) for g in head_leaves(grads, 0))
    assert all(np.any(g != 0) for g in jax.tree.leaves(grads["params"]["trunk_1"]))
    updates, _ = trainer.make_optimizer(hp).update(grads, runner.opt_state, runner.params)
    new = jax.tree.map(lambda p, u: p + u, runner.params, updates)
    assert_trees_equal(head_params(runner.params["params"], 1), head_params(new["params"], 1))
    changed = lambda old, now: jax.tree.leaves(
        jax.tree.map(lambda b, a: bool(np.any(b != a)), old, now)
    )
    trunk = lambda p: {k: v for k, v in p["params"].items() if k.startswith("trunk")}
    assert all(changed(trunk(runner.params), trunk(new)))  # the shared layers and head 0 move
    assert all(changed(head_params(runner.params["params"], 0), head_params(new["params"], 0)))
    # The single-head DQN has no such protection: CartPole moves the head Acrobot uses.
    single = two_task_trainer("dqn")
    params = jax.jit(single.init)(jax.random.key(0)).params
    grads = jax.jit(jax.grad(single.task_loss), static_argnums=1)(params, 0, batch, target, hp)
    assert single.head(1) == 0 and all(np.any(g != 0) for g in head_leaves(grads, 0))


@pytest.fixture(scope="module")
def truncating_run():
    """Twelve random steps of CartPole with a 5-step time limit, no updates."""
    nominal = envs.CartPoleParams(max_steps_in_episode=5)
    sets = (uncertainty.paper_set("CartPole", 0, nominal=nominal),)
    trainer = deep.make_train(
        small(algo="rodqn", gamma=GAMMA, max_steps=12, chunk_steps=12, learning_starts=99), sets
    )
    runner, metrics = jax.jit(trainer.run_chunk)(trainer.init(jax.random.key(0)))
    return trainer, runner, metrics


def test_truncation_is_stored_and_bootstrapped_as_non_terminal(truncating_run):
    trainer, runner, metrics = truncating_run
    rows = jax.tree.map(lambda x: np.asarray(x[0, :12]), runner.buffer.data)
    assert int(metrics["episodes"][0]) == 2 and int(runner.env_state.time[0]) == 2
    assert not rows.terminated.any()  # two time limits, no pole fell
    for last in (4, 9):  # the truncated steps keep their real outcome, not the reset state
        expected = envs.cartpole.transition(rows.state[last], rows.action[last], trainer.nominal(0))
        np.testing.assert_allclose(rows.next_state[last], expected, rtol=1e-6)
        assert np.abs(rows.state[last + 1] - rows.next_state[last]).max() > 1e-3
        assert np.abs(rows.state[last + 1]).max() <= 0.05  # the next row starts from a reset
    batch = jax.tree.map(lambda x: jnp.asarray(x[[4, 9]]), rows)
    nominal = deep.make_train(small(algo="odqn", gamma=GAMMA), trainer.uncertainty)
    target_params = random_params(nominal, 0)
    q_next = nominal.q_values(
        target_params, 0, pad_observation(batch.next_state, nominal.input_size)
    )
    bootstrap = 1.0 + GAMMA * np.max(np.asarray(q_next), axis=1)
    assert np.all(np.abs(bootstrap - 1.0) > 0.1)
    hp = nominal.config.hyperparams()
    y = nominal.td_target(target_params, 0, batch, hp, target_params)
    np.testing.assert_allclose(y, bootstrap, rtol=1e-6)  # bootstrapped through the time limit
    ended = batch.replace(terminated=jnp.ones(2, bool))  # a real termination: no bootstrap
    np.testing.assert_array_equal(
        nominal.td_target(target_params, 0, ended, hp, target_params), [1.0, 1.0]
    )


@pytest.fixture(scope="module")
def chunked():
    trainer = agent_of(small(algo="rodqn"))
    return trainer, jax.jit(trainer.init), jax.jit(trainer.run_chunk)


def test_distinct_seeds_give_distinct_initialisations_and_exploration(chunked):
    _, init, run_chunk = chunked
    runners = jax.vmap(init)(jax.random.split(jax.random.key(0), 2))
    runners, _ = jax.vmap(run_chunk)(runners)
    first, second = (jax.tree.map(lambda x, i=i: x[i], runners) for i in (0, 1))
    assert not any(jax.tree.leaves(jax.tree.map(np.allclose, first.params, second.params)))
    actions = np.asarray(runners.buffer.data.action[:, 0, :50])
    assert (actions[0] != actions[1]).mean() > 0.2  # independent exploration
    assert not np.allclose(runners.buffer.data.state[0], runners.buffer.data.state[1])
    again, _ = run_chunk(init(jax.random.split(jax.random.key(0), 2)[0]))
    np.testing.assert_array_equal(again.buffer.data.action, runners.buffer.data.action[0])


def test_a_run_resumes_exactly_from_a_host_copy_of_its_state(chunked):
    trainer, init, run_chunk = chunked
    straight, _ = run_chunk(run_chunk(init(jax.random.key(5)))[0])
    halfway, _ = run_chunk(init(jax.random.key(5)))
    restored = jax.tree.map(lambda x: jnp.asarray(np.array(x)), jax.device_get(halfway))
    resumed, metrics = run_chunk(restored)
    assert_trees_equal(straight, resumed)
    assert int(resumed.updates) == 100 - 20 + 1 and bool(metrics["nonfinite_loss"]) is False
    whole, per_chunk = jax.jit(trainer.train)(jax.random.key(5))
    np.testing.assert_array_equal(whole.buffer.data.action, straight.buffer.data.action)
    assert per_chunk["loss"].shape == (2,)


def test_a_nonfinite_loss_is_reported_with_its_step(chunked):
    _, init, run_chunk = chunked
    runner = init(jax.random.key(0))
    runner = runner.replace(params=jax.tree.map(lambda p: p * jnp.nan, runner.params))
    _, metrics = run_chunk(runner)
    assert bool(metrics["nonfinite_loss"]) and int(metrics["first_nonfinite_step"]) == 20
    _, healthy = run_chunk(init(jax.random.key(0)))
    assert int(healthy["first_nonfinite_step"]) == -1


def test_the_episode_budget_stops_acting_and_then_freezes_the_run():
    config = small(total_episodes=3, chunk_steps=200, max_steps=400, buffer_size=256)
    trainer = deep.make_train(config, config.uncertainty_sets())
    run_chunk = jax.jit(trainer.run_chunk)
    runner, metrics = run_chunk(trainer.init(jax.random.key(0)))
    assert int(metrics["episodes"][0]) == 3 and bool(metrics["done"])
    assert int(metrics["env_steps"][0]) < 200  # stopped at the third episode's end
    assert int(np.asarray(runner.buffer.size)[0]) == int(metrics["env_steps"][0])
    later, _ = run_chunk(runner)
    assert_trees_equal(runner, later)


def test_an_episode_budget_not_yet_spent_changes_nothing():
    """The budget masks finished seeds; until then a run is the run without a budget.

    Equal up to float32 rounding (the two compile to different programs), and exactly in
    every count: the same episodes, steps and updates.
    """
    config = small(chunk_steps=200, max_steps=400, buffer_size=256)
    runs = []
    for total in (None, 10_000):
        trainer = agent_of(dataclasses.replace(config, total_episodes=total))
        runs.append(jax.jit(jax.vmap(trainer.train))(jax.random.split(jax.random.key(3), 2)))
    (unbudgeted, _), (budgeted, _) = runs
    assert int(np.asarray(budgeted.episodes).min()) > 0  # episodes ended, under the budget

    def close(a, b):
        if jnp.issubdtype(a.dtype, jnp.floating):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
        else:
            np.testing.assert_array_equal(a, b)

    jax.tree.map(close, unbudgeted, budgeted)


def test_domain_randomisation_acts_in_models_of_the_set():
    sets = (uncertainty.from_values(envs.CartPoleParams(), length=[1.5, 3.0]),)
    config = small(
        algo="dr",
        num_models=2,
        max_steps=200,
        chunk_steps=200,
        buffer_size=256,
        learning_starts=999,
    )
    trainer = deep.make_train(config, sets)
    runner, _ = jax.jit(trainer.run_chunk)(trainer.init(jax.random.key(0)))
    rows = jax.tree.map(lambda x: x[0, :200], runner.buffer.data)
    step = jax.vmap(envs.cartpole.transition, in_axes=(0, 0, None))

    def error(params):
        return np.abs(np.asarray(step(rows.state, rows.action, params) - rows.next_state)).max(1)

    per_model = np.stack([error(sets[0].model(m)) for m in range(2)])
    assert (per_model.min(axis=0) < 1e-6).all()  # every step came from a model of the set
    assert (per_model < 1e-6).any(axis=1).all()  # both models were drawn
    assert (error(trainer.nominal(0)) > 1e-6).mean() > 0.9  # not the nominal model


def test_a_short_fixed_seed_run_learns_cartpole_beyond_random():
    config = small(
        algo="odqn",
        max_steps=15_000,
        chunk_steps=15_000,
        hidden_size=64,
        batch_size=64,
        buffer_size=15_000,
        learning_starts=500,
        exploration_steps=5_000,
        learning_rate=1e-3,
        target_update_every=1,
        target_tau=0.01,
    )  # greedy returns of seeds 0-3 at this budget, measured: 123, 127, 124, 187
    trainer = deep.make_train(config, config.uncertainty_sets())
    runner, metrics = jax.jit(trainer.train)(jax.random.key(0))
    env, grid = trainer.envs[0], jax.tree.map(lambda x: x[None], trainer.nominal(0))
    returns, _ = jax.jit(
        lambda r, k: evaluate_grid(env, trainer.greedy_policy(r.params, 0), grid, k, 20)
    )(runner, jax.random.key(1))
    random_policy = lambda key, obs: jax.random.randint(key, (), 0, 2)
    baseline, _ = evaluate_grid(env, random_policy, grid, jax.random.key(1), 20)
    assert float(baseline.mean()) < 30
    assert float(returns.mean()) > 100, (returns, metrics["episode_return"])
