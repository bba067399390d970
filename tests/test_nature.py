"""One nature for every family: the models each environment acts in, drawn at every reset,
then the reset in the model drawn; the same draws and resets in every family."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SMALL_DEEP

from robust_options import algorithms, envs, nature
from robust_options.envs import boxes, sets
from robust_options.qlearning.layout import by_task, task_slice

CARTPOLE = envs.make("CartPole")
PAPER = sets.paper_set("CartPole", 0)
BOX = boxes.held_points(
    boxes.box(CARTPOLE.default_params, length=(0.5, 5.0), masspole=(0.05, 0.5)), 4, 0
)


class Rates:
    """The traced fields a nature reads."""

    worst_model_rate = jnp.float32(0.5)
    acting_model = jnp.float32(2)


def test_each_kind_draws_where_it_says():
    key = jax.random.key(0)
    nominal = nature.start(nature.Nature.of("nominal", PAPER, 64), key, Rates)
    assert (np.asarray(nominal.index) == nature.DRAWN).all()
    np.testing.assert_allclose(nominal.params.length, PAPER.nominal.length)
    fixed = nature.start(nature.Nature.of("fixed", PAPER, 64), key, Rates)
    np.testing.assert_allclose(fixed.params.length, PAPER.params.length[2])
    held = nature.start(nature.Nature.of("uniform", PAPER, 256), key, Rates)
    index = np.asarray(held.index)
    assert set(index) == set(range(len(PAPER)))  # every held model, and only those
    np.testing.assert_allclose(held.params.length, np.asarray(PAPER.params.length)[index])
    boxed = nature.start(nature.Nature.of("uniform", BOX, 256), key, Rates)
    unit = np.asarray(boxed.unit)
    assert (np.asarray(boxed.index) == nature.DRAWN).all() and unit.shape == (256, 2)
    assert unit.min() >= 0 and unit.max() <= 1 and unit.std(axis=0).min() > 0.2
    np.testing.assert_allclose(boxed.params.length, 0.5 + 4.5 * unit[:, 0], rtol=1e-6)


def test_the_worst_kind_sends_its_share_to_the_worst_recent_model_or_a_found_one():
    n, worst = 2000, 3
    task = nature.Nature.of("worst", PAPER, n)
    state = nature.start(task, jax.random.key(0), Rates)
    returns = jnp.array([50.0, 40.0, 60.0, 10.0, 30.0, 20.0])[: len(PAPER)]
    state = state.replace(model_return=returns, model_episodes=jnp.ones(len(PAPER), jnp.int32))
    drawn = nature.draw(task, state, jax.random.key(1), Rates)
    share = np.mean(np.asarray(drawn.index) == worst)
    assert 0.5 < share < 0.5 + 1.5 / len(PAPER)  # its share, plus the uniform draws' 1/K
    found = nature.Nature.of("worst", BOX, n, found=4)
    state = nature.start(found, jax.random.key(0), Rates)
    state = state.replace(found_unit=jnp.full((4, 2), 0.25), found_count=jnp.int32(1))
    drawn = nature.draw(found, state, jax.random.key(1), Rates)
    at_found = np.all(np.asarray(drawn.unit) == 0.25, axis=1)
    assert 0.45 < at_found.mean() < 0.55
    np.testing.assert_allclose(np.asarray(drawn.params.length)[at_found], 0.5 + 4.5 * 0.25)


def test_an_episode_ends_by_recording_drawing_then_resetting_in_the_model_drawn():
    task = nature.Nature.of("uniform", BOX, 8)
    state, obs, env_state = nature.start_task(task, CARTPOLE, jax.random.key(0), Rates)
    finished = jnp.array([True, False] * 4)
    ret = jnp.arange(8.0)
    key = jax.random.key(5)
    after, reset, new_obs = nature.end_episodes(
        task, state, CARTPOLE, env_state, obs, ret, finished, key, Rates, window=4
    )
    drawn = nature.draw(task, state, nature.named_key(key, "draw"), Rates)
    keys = jax.random.split(nature.named_key(key, "reset"), 8)
    want_obs, want_state = jax.vmap(CARTPOLE.reset)(keys, drawn.params)
    for j in range(8):
        if finished[j]:  # the new model, and a reset in it
            np.testing.assert_array_equal(after.unit[j], drawn.unit[j])
            np.testing.assert_array_equal(reset.physics[j], want_state.physics[j])
            np.testing.assert_array_equal(new_obs[j], want_obs[j])
        else:  # as it was
            np.testing.assert_array_equal(after.unit[j], state.unit[j])
            np.testing.assert_array_equal(reset.physics[j], env_state.physics[j])
    held = nature.Nature.of("uniform", PAPER, 4)
    state, obs, env_state = nature.start_task(held, CARTPOLE, jax.random.key(0), Rates)
    state = state.replace(index=jnp.array([1, 1, 2, nature.DRAWN]))
    after, _, _ = nature.end_episodes(
        held, state, CARTPOLE, env_state, obs, jnp.array([3.0, 5.0, 7.0, 9.0]),
        jnp.array([True, True, False, True]), key, Rates, window=4,
    )  # fmt: skip
    np.testing.assert_allclose(after.model_return[1], 4.0)  # the mean of its two episodes
    np.testing.assert_array_equal(after.model_episodes, [0, 2, 0, 0, 0, 0][: len(PAPER)])


def test_the_return_ring_keeps_the_last_episodes_in_environment_order():
    ring = nature.push_returns(jnp.zeros(3), jnp.int32(2), jnp.array([1.0, 2.0, 3.0]),
                               jnp.array([True, False, True]))  # fmt: skip
    np.testing.assert_array_equal(ring, [3.0, 0.0, 1.0])
    assert float(nature.recent_mean(ring, jnp.int32(4))) == pytest.approx(4 / 3)
    assert np.isnan(nature.recent_mean(jnp.zeros(3), jnp.int32(0)))
    # More episodes than the window end at once: the last ones are kept, none collide.
    many = nature.push_returns(jnp.zeros(2), jnp.int32(1), jnp.arange(1.0, 6.0), jnp.ones(5, bool))
    np.testing.assert_array_equal(many, [4.0, 5.0])


@pytest.mark.parametrize(("q_algo", "ac_algo"), [("dr", "ppo-dr"), ("dr-worst", "ppo-dr-worst")])
@pytest.mark.parametrize(
    "spec", ["CartPole:length=0.5~5,masspole=0.05~0.5", "CartPole:length=0.5:5:4"]
)
def test_the_q_learners_and_the_actor_critic_draw_the_same_models_and_resets(q_algo, ac_algo, spec):
    shared = {"tasks": ("CartPole",), "num_envs": 4, "uncertainty": (spec,), "return_window": 8}
    q = algorithms.make_train(q_algo, {**SMALL_DEEP, **shared, "max_steps": 96, "chunk_steps": 48})
    ac = algorithms.make_train(ac_algo, {**shared, "max_steps": 128, "num_steps": 32})
    key = jax.random.key(7)
    q_state, ac_state = q.start(key), ac.start(key)
    chex.assert_trees_all_equal(q_state.nature[0], ac_state.tasks[0].nature)
    q_envs = task_slice(by_task(q_state.env_state, 1), 0)
    chex.assert_trees_all_equal(q_envs, ac_state.tasks[0].env_state)
