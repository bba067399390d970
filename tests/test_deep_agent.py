"""The deep agents' run: acting, chunks and resumes, episode budgets, learning."""

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import (
    agent_of,
    head_params,
    random_batch,
    random_transitions,
    small_deep,
    small_two_models,
    two_task_trainer,
)

from robust_options import envs, qlearning
from robust_options.envs import sets as model_sets
from robust_options.evaluate import evaluate_grid
from robust_options.qlearning import acting, replay, schedule, targets, update

# Acting ----------------------------------------------------------------------------------


def task_loss(agent, params, task, batch, target, hp):
    """Mean Huber TD loss of ``task``'s head alone on a batch of that task's transitions."""
    q = agent.q_values(params, task, agent.observe(task, batch.state, agent.nominal(task)))
    return targets.huber_td_loss(q, batch.action, target, hp.huber_delta)


def test_domain_randomisation_acts_in_models_of_the_set():
    sets = (model_sets.from_values(envs.CartPoleParams(), length=[1.5, 3.0]),)
    config = small_deep(
        algo="dr",
        num_models=2,
        max_steps=200,
        chunk_steps=200,
        buffer_size=256,
        learning_starts=999,
    )
    trainer = qlearning.make_dqn(config, sets)
    runner, _ = jax.jit(trainer.run_chunk)(trainer.init(jax.random.key(0)))
    rows = jax.tree.map(lambda x: x[0, :200], runner.buffer.data)
    step = jax.vmap(envs.cartpole.transition, in_axes=(0, 0, None))

    def error(params):
        return np.abs(np.asarray(step(rows.state, rows.action, params) - rows.next_state)).max(1)

    per_model = np.stack([error(sets[0].model(m)) for m in range(2)])
    assert (per_model.min(axis=0) < 1e-6).all()  # every step came from a model of the set
    assert (per_model < 1e-6).any(axis=1).all()  # both models were drawn
    assert (error(trainer.agent.nominal(0)) > 1e-6).mean() > 0.9  # not the nominal model


@pytest.fixture(scope="module")
def four_envs():
    """Four CartPole environments, 40 scan steps (160 env steps), no updates."""
    trainer = agent_of(
        small_two_models(num_envs=4, max_steps=160, chunk_steps=160, learning_starts=999)
    )
    runner, metrics = jax.jit(trainer.run_chunk)(trainer.init(jax.random.key(0)))
    return trainer, runner, metrics


def test_num_envs_stores_every_environments_transition_and_counts_env_steps(four_envs):
    trainer, runner, metrics = four_envs
    assert int(runner.step) == 40 and int(metrics["env_steps"][0]) == 160
    assert int(runner.buffer.size[0]) == 160 and runner.env_state.time.shape == (4,)
    rows = jax.tree.map(lambda x: np.asarray(x[0, :160]), runner.buffer.data)
    step = jax.vmap(lambda s, a: envs.cartpole.transition(s, a, trainer.agent.nominal(0)))
    np.testing.assert_allclose(step(rows.state, rows.action), rows.next_state, atol=1e-6)
    # rows are (scan step, env) in order: env j's next row continues its episode or resets
    by_env = jax.tree.map(lambda x: x.reshape(40, 4, *x.shape[1:]), rows)
    follows = np.all(by_env.state[1:] == by_env.next_state[:-1], axis=-1)
    np.testing.assert_array_equal(follows, ~by_env.terminated[:-1])
    assert len(np.unique(by_env.state[0], axis=0)) == 4  # distinct resets per env
    assert int(metrics["episodes"][0]) == int(rows.terminated.sum()) > 4
    np.testing.assert_allclose(
        metrics["epsilon"], trainer.agent.epsilon(jnp.int32(160), trainer.config.hyperparams())
    )


def test_one_env_keeps_the_single_env_key_stream():
    """With ``num_envs=1`` a step draws its action and env step from the keys it always did."""
    trainer = agent_of(small_two_models(epsilon_start=0.5, epsilon_end=0.5))
    runner, keys = jax.jit(trainer.init)(jax.random.key(3)), jax.random.split(jax.random.key(4), 16)
    collect = jax.vmap(functools.partial(acting.collect, trainer.agent), in_axes=(None, 0, None))
    collected = jax.jit(collect)(runner, keys, jnp.array([True]))
    state, nominal = jax.tree.map(lambda x: x[0], runner.env_state), trainer.agent.nominal(0)
    obs = trainer.agent.observe(0, state.physics, nominal)

    def by_hand(key):  # the keys of the single-environment loop: fold_in(key, task)
        act_key, env_key, _ = jax.random.split(key, 3)
        eps = jnp.float32(0.5)
        action = trainer.agent.act(runner.params, 0, obs, jax.random.fold_in(act_key, 0), eps)
        step = trainer.agent.envs[0].step(jax.random.fold_in(env_key, 0), state, action, nominal)
        return action, step[1].physics

    actions, physics = jax.jit(jax.vmap(by_hand))(keys)
    assert len(np.unique(actions)) == 2  # epsilon 0.5: both actions occur
    np.testing.assert_array_equal(collected.buffer.data.action[:, 0, 0], actions)
    np.testing.assert_allclose(collected.env_state.physics[:, 0], physics, atol=1e-6)


# Chunks ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def chunked():
    trainer = agent_of(small_deep(algo="rodqn"))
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
    chex.assert_trees_all_equal(straight, resumed)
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


# Episode budgets -------------------------------------------------------------------------


def test_the_episode_budget_stops_acting_and_then_freezes_the_run():
    config = small_deep(total_episodes=3, chunk_steps=200, max_steps=400, buffer_size=256)
    trainer = qlearning.make_dqn(config, config.uncertainty_sets())
    run_chunk = jax.jit(trainer.run_chunk)
    runner, metrics = run_chunk(trainer.init(jax.random.key(0)))
    assert int(metrics["episodes"][0]) == 3 and bool(metrics["done"])
    assert int(metrics["env_steps"][0]) < 200  # stopped at the third episode's end
    assert int(np.asarray(runner.buffer.size)[0]) == int(metrics["env_steps"][0])
    later, _ = run_chunk(runner)
    chex.assert_trees_all_equal(runner, later)


def test_each_task_stops_acting_at_its_share_of_the_budget_while_the_other_goes_on():
    """Two tasks, 4 episodes: 2 each. CartPole's random episodes are short, Acrobot's last
    its 55-step time limit, so CartPole stops first and Acrobot keeps acting, then stops
    mid-chunk."""
    sets = (
        model_sets.paper_set("CartPole", 0, 1),
        model_sets.paper_set("Acrobot", 0, 1, nominal=envs.AcrobotParams(max_steps_in_episode=55)),
    )
    config = small_deep(
        algo="odqn",
        tasks=("CartPole", "Acrobot"),
        total_episodes=4,
        max_steps=300,
        chunk_steps=20,
        buffer_size=300,
        learning_starts=999,
        num_models=1,
        hidden_size=8,
    )
    trainer = qlearning.make_dqn(config, sets)
    assert schedule.episodes_per_task(trainer.config) == 2
    run_chunk = jax.jit(trainer.run_chunk)
    runner = trainer.init(jax.random.key(0))
    steps, episodes, done = [], [], []
    for _ in range(config.num_chunks):
        runner, metrics = run_chunk(runner)
        steps.append(np.asarray(metrics["env_steps"]))
        episodes.append(np.asarray(metrics["episodes"]))
        done.append(bool(metrics["done"]))
    steps, episodes = np.stack(steps), np.stack(episodes)  # (chunks, tasks)
    np.testing.assert_array_equal(episodes[-1], [2, 2])  # each task its share, no more
    assert episodes.max() == 2
    stopped = [int(np.argmax(episodes[:, k] == 2)) for k in range(2)]  # chunk of the last one
    assert stopped[0] < stopped[1] < len(steps) - 1, stopped
    for k in range(2):  # a task's env steps freeze from the chunk its share ended in
        assert (steps[stopped[k] :, k] == steps[stopped[k], k]).all(), steps[:, k]
        assert (np.diff(steps[: stopped[k] + 1, k]) > 0).all()
    # ... while the other task goes on: Acrobot acts in every chunk until its own stop
    assert (np.diff(steps[stopped[0] : stopped[1], 1]) == 20).all(), steps[:, 1]
    assert steps[-1, 0] < steps[-1, 1] == 110 < (stopped[1] + 1) * 20  # stopped mid-chunk
    assert done == [i >= stopped[1] for i in range(len(done))]
    size = np.asarray(runner.buffer.size)
    np.testing.assert_array_equal(size, steps[-1])  # nothing stored after a task stopped
    # The stop falls exactly at the end of the share's last episode: CartPole's last stored
    # row is its second termination, Acrobot's is its 110th step (two 55-step episodes).
    ended = np.asarray(runner.buffer.data.terminated[0, : size[0]])
    assert ended.sum() == 2 and ended[-1]
    assert size[1] == 110 and not np.asarray(runner.buffer.data.terminated[1, :110]).any()


def test_an_episode_budget_not_yet_spent_changes_nothing():
    """The budget masks finished seeds; until then a run is the run without a budget.

    Equal up to float32 rounding (the two compile to different programs), and exactly in
    every count: the same episodes, steps and updates.
    """
    config = small_deep(chunk_steps=200, max_steps=400, buffer_size=256)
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


# Learning --------------------------------------------------------------------------------


def head_leaves(params, head):
    return jax.tree.leaves(head_params(params["params"], head))


def test_a_cartpole_only_batch_leaves_the_acrobot_head_unchanged():
    trainer = two_task_trainer("odqn")
    runner = jax.jit(trainer.init)(jax.random.key(0))
    batch = random_transitions(
        trainer.agent.envs[0], trainer.agent.nominal(0), jax.random.key(3), 32
    )
    hp = trainer.config.hyperparams()
    target = targets.td_target(trainer.agent, runner.target_params, 0, batch, hp, runner.params)
    loss = jax.grad(functools.partial(task_loss, trainer.agent))
    grads = jax.jit(loss, static_argnums=1)(runner.params, 0, batch, target, hp)
    assert all(np.all(g == 0) for g in head_leaves(grads, 1))
    assert all(np.any(g != 0) for g in head_leaves(grads, 0))
    assert all(np.any(g != 0) for g in jax.tree.leaves(grads["params"]["trunk_1"]))
    updates, _ = update.make_optimizer(trainer.config, hp).update(
        grads, runner.opt_state, runner.params
    )
    new = jax.tree.map(lambda p, u: p + u, runner.params, updates)
    chex.assert_trees_all_equal(
        head_params(runner.params["params"], 1), head_params(new["params"], 1)
    )
    changed = lambda old, now: jax.tree.leaves(
        jax.tree.map(lambda b, a: bool(np.any(b != a)), old, now)
    )
    trunk = lambda p: {k: v for k, v in p["params"].items() if k.startswith("trunk")}
    assert all(changed(trunk(runner.params), trunk(new)))  # the shared layers and head 0 move
    assert all(changed(head_params(runner.params["params"], 0), head_params(new["params"], 0)))
    # The single-head DQN has no such protection: CartPole moves the head Acrobot uses.
    single = two_task_trainer("dqn")
    params = jax.jit(single.init)(jax.random.key(0)).params
    single_loss = jax.grad(functools.partial(task_loss, single.agent))
    grads = jax.jit(single_loss, static_argnums=1)(params, 0, batch, target, hp)
    assert single.agent.head(1) == 0 and all(np.any(g != 0) for g in head_leaves(grads, 0))


def test_updates_per_step_updates_that_often_and_one_is_a_plain_update():
    config = small_two_models(updates_per_step=3, num_envs=2, anneal_lr=True, max_steps=40)
    trainer = qlearning.make_dqn(config, config.uncertainty_sets())
    runner = jax.jit(trainer.train)(jax.random.key(0))[0]
    due = 40 // 2 - 20 // 2 + 1  # scan steps with steps * num_envs >= learning_starts
    assert int(runner.updates) == 3 * due
    schedule = qlearning.learning_rate(trainer.config, trainer.config.learning_rate)
    assert float(schedule(3 * due - 1)) > 0 and float(schedule(3 * due)) == 0  # anneals to 0

    one = agent_of(small_two_models())
    runner, key = jax.jit(one.init)(jax.random.key(1)), jax.random.key(2)
    items = jax.tree.map(lambda x: x[None], random_batch(one, jax.random.key(3), 32))
    runner = runner.replace(buffer=replay.extend(runner.buffer, items, jnp.array([True])))
    learned, loss = jax.jit(one.learn)(runner, key)
    batch = replay.sample(runner.buffer, key, 8)
    one_update = jax.jit(functools.partial(update.update, one.agent))
    args = (runner.params, runner.target_params, runner.opt_state, batch, runner.hyperparams)
    params, _, expected = one_update(*args)
    np.testing.assert_allclose(loss, expected, rtol=1e-6)
    chex.assert_trees_all_close(learned.params, params, rtol=1e-6, atol=1e-7)


def test_a_short_fixed_seed_run_learns_cartpole_beyond_random():
    config = small_deep(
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
    trainer = qlearning.make_dqn(config, config.uncertainty_sets())
    runner, metrics = jax.jit(trainer.train)(jax.random.key(0))
    env, grid = trainer.agent.envs[0], jax.tree.map(lambda x: x[None], trainer.agent.nominal(0))
    returns, _ = jax.jit(
        lambda r, k: evaluate_grid(env, trainer.agent.greedy_policy(r.params, 0), grid, k, 20)
    )(runner, jax.random.key(1))
    random_policy = lambda key, obs: jax.random.randint(key, (), 0, 2)
    baseline, _ = evaluate_grid(env, random_policy, grid, jax.random.key(1), 20)
    assert float(baseline.mean()) < 30
    assert float(returns.mean()) > 100, (returns, metrics["episode_return"])
