"""Which models the deep agents act in (the natures) and the alternating-task schedule."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import head_params, small_deep
from scipy import stats

from robust_options import envs, nature, qlearning
from robust_options.envs import sets as model_sets
from robust_options.qlearning.layout import task_slice

CARTPOLE_SET = (model_sets.from_values(envs.CartPoleParams(), length=[0.5, 1.5, 3.0, 4.5]),)

# The per-model return estimates -------------------------------------------------------


def test_record_returns_is_the_exact_mean_then_an_average_of_rate_one_over_window():
    mean, count = jnp.zeros(3), jnp.zeros(3, jnp.int32)
    record = lambda m, c, model, ret, done: nature.record_returns(
        m, c, jnp.array(model), jnp.array(ret, jnp.float32), jnp.array(done), window=2
    )
    mean, count = record(mean, count, [1], [10.0], [True])
    np.testing.assert_allclose(mean, [0, 10, 0])
    mean, count = record(mean, count, [1], [99.0], [False])  # unfinished: no change
    np.testing.assert_allclose(mean, [0, 10, 0])
    mean, count = record(mean, count, [1], [20.0], [True])
    np.testing.assert_allclose(mean, [0, 15, 0])  # the exact mean of two
    mean, count = record(mean, count, [1], [30.0], [True])
    np.testing.assert_allclose(mean, [0, 22.5, 0])  # then 15 + (30 - 15) / 2
    # Two environments finishing together in models 0 and 2, and two in model 2.
    mean, count = record(mean, count, [0, 2], [4.0, 8.0], [True, True])
    np.testing.assert_allclose(mean, [4, 22.5, 8])
    mean, count = record(mean, count, [2, 2], [2.0, 6.0], [True, True])
    np.testing.assert_allclose(mean, [4, 22.5, 8 + (4 - 8) * 2 / 2])
    np.testing.assert_array_equal(count, [1, 3, 3])
    # An episode at a box point or a found model (DRAWN) is credited to no held model.
    same = record(mean, count, [nature.DRAWN], [-50.0], [True])
    np.testing.assert_array_equal(same[0], mean)
    np.testing.assert_array_equal(same[1], count)


def test_the_worst_model_is_an_unvisited_one_else_the_lowest_with_ties_broken_at_random():
    keys = jax.random.split(jax.random.key(0), 200)
    pick = jax.vmap(nature.worst_model, in_axes=(None, None, 0))
    unvisited = pick(jnp.array([1.0, -5.0, 3.0, 2.0]), jnp.array([1, 1, 0, 0]), keys)
    assert set(np.asarray(unvisited).tolist()) == {2, 3}  # both, never a visited one
    lowest = pick(jnp.array([1.0, -5.0, 3.0]), jnp.array([4, 4, 4]), keys)
    assert set(np.asarray(lowest).tolist()) == {1}
    tied = pick(jnp.array([2.0, 7.0, 2.0]), jnp.array([4, 4, 4]), keys)
    assert set(np.asarray(tied).tolist()) == {0, 2}


# The natures' draws -------------------------------------------------------------------


def drawn(algo, n=64, **changes):
    """The nature state of ``n`` environments after one draw by the agent's nature, for
    stats where model 2 has the lowest return (each draw independent of the others)."""
    config = small_deep(
        algo=algo,
        num_envs=n,
        return_window=n,
        buffer_size=max(n, 128),
        max_steps=2 * n,
        chunk_steps=n,
        **changes,
    )
    agent = qlearning.make_dqn(config, CARTPOLE_SET).agent
    (task,), hp = agent.natures, config.hyperparams()
    state = nature.start(task, jax.random.key(0), hp).replace(
        model_return=jnp.array([200.0, 150.0, 20.0, 90.0]),
        model_episodes=jnp.full((4,), 5, jnp.int32),
    )
    return nature.draw(task, state, jax.random.key(1), hp)


def draws(algo, n=64, **changes):
    """The held model index each of ``n`` environments draws (:func:`drawn`)."""
    return np.asarray(drawn(algo, n, **changes).index)


def test_dr_worst_at_rate_zero_draws_what_dr_draws_and_at_rate_one_the_worst_model():
    np.testing.assert_array_equal(draws("dr-worst", worst_model_rate=0.0), draws("dr"))
    assert (draws("dr-worst", worst_model_rate=1.0) == 2).all()
    # At rate 1/2 each environment draws the worst model (2) with probability
    # p = 1/2 + 1/2 * 1/4 = 5/8 (picked, or not picked and drawn uniformly from the 4), so
    # the count of 2s among n independent draws is Binomial(n, 5/8). With n = 4096 its
    # central 99.9% interval is [2458, 2662] draws, a rate within 0.600-0.650 (p +- 0.025):
    # a correct nature lands in it for 999 keys in 1000, while one with p = 1/2 (say, the
    # worst at the rate and else one of the other three) or p = 3/4 lands in it with
    # probability below 1e-40. (At n = 64 the same interval would be 0.42-0.81.)
    n, p = 4096, 0.5 + 0.5 / 4
    low, high = stats.binom.interval(0.999, n, p)
    half = draws("dr-worst", n, worst_model_rate=0.5)
    assert low <= (half == 2).sum() <= high, ((half == 2).sum(), low, high)
    # The other three models share the rest: each Binomial(n, 1/8), each in its own 99.9%
    # interval, [444, 583] (1/6 each, the nature above with p = 1/2, gives about 683).
    others = [int((half == m).sum()) for m in (0, 1, 3)]
    low, high = stats.binom.interval(0.999, n, 1 / 8)
    assert all(low <= c <= high for c in others), (others, low, high)


def test_the_nominal_natures_draw_the_nominal_model_and_the_oracle_its_fixed_one():
    nominal = CARTPOLE_SET[0].nominal
    for algo in ("odqn", "odqn-adversary"):  # the per-step adversary resets in it too
        state = drawn(algo)
        assert (np.asarray(state.index) == nature.DRAWN).all()  # credited to no held model
        for name in ("length", "masspole", "masscart"):
            np.testing.assert_array_equal(getattr(state.params, name), getattr(nominal, name))
    oracle = drawn("oracle", acting_model=3)
    assert (np.asarray(oracle.index) == 3).all()
    np.testing.assert_array_equal(oracle.params.length, np.float32(4.5))


def steps_match(trainer, runner, params):
    """Whether every stored CartPole transition is a step of model ``params``."""
    rows = jax.tree.map(lambda x: x[0, : int(runner.buffer.size[0])], runner.buffer.data)
    step = jax.vmap(envs.cartpole.transition, in_axes=(0, 0, None))
    error = np.abs(np.asarray(step(rows.state, rows.action, params) - rows.next_state)).max(1)
    return error < 1e-6


def test_the_oracle_acts_in_its_model_in_every_episode():
    # 150 does not divide max_steps: a chunk of 150 steps, then the last 50.
    config = small_deep(algo="oracle", acting_model=2, max_steps=200, chunk_steps=150)
    trainer = qlearning.make_dqn(config, CARTPOLE_SET)
    assert config.num_chunks == 2 and config.notes()
    run_chunk = jax.jit(trainer.run_chunk)
    first, halfway = run_chunk(trainer.init(jax.random.key(0)))
    runner, metrics = run_chunk(first)
    assert [int(m["env_steps"][0]) for m in (halfway, metrics)] == [150, config.max_steps]
    # episodes counts since the start (trainer.METRICS): the second chunk's are added.
    assert int(metrics["episodes"][0]) == int(runner.episodes[0]) > 3
    assert int(metrics["episodes"][0]) > int(halfway["episodes"][0]) > 0
    assert steps_match(trainer, runner, CARTPOLE_SET[0].model(2)).all()
    assert not steps_match(trainer, runner, CARTPOLE_SET[0].model(0)).all()
    with pytest.raises(ValueError, match="acting_model.*4 models"):
        qlearning.make_dqn(small_deep(algo="oracle", acting_model=4), CARTPOLE_SET)


def test_dr_worst_acts_most_in_the_model_where_it_does_worst():
    """Early in training the shortest pole falls first: its episodes return least."""
    sets = (model_sets.from_values(envs.CartPoleParams(), length=[5.0, 0.5, 3.0, 4.0]),)
    config = small_deep(algo="dr-worst", worst_model_rate=0.9, max_steps=2000, chunk_steps=2000)
    trainer = qlearning.make_dqn(config, sets)
    runner, _ = jax.jit(trainer.run_chunk)(trainer.init(jax.random.key(0)))
    episodes = np.asarray(runner.nature[0].model_episodes)
    assert episodes.argmax() == 1 and episodes[1] > 0.6 * episodes.sum()
    returns = np.asarray(runner.nature[0].model_return)
    assert returns.argmin() == 1


# The alternating schedule ---------------------------------------------------------------


def alternating(algo="odqn"):
    """Two tasks taking turns; Acrobot's episodes cut at 30 steps so turns come often."""
    config = small_deep(
        algo=algo,
        tasks=("CartPole", "Acrobot"),
        schedule="alternate",
        learning_starts=10,
        max_steps=200,
        chunk_steps=200,
        anneal_lr=False,
    )
    short = envs.AcrobotParams(max_steps_in_episode=30)
    acrobot = model_sets.from_values(short, link_mass_1=[1.0])
    cartpole = model_sets.from_values(envs.CartPoleParams(), length=[0.5])
    return qlearning.make_dqn(config, (cartpole, acrobot))


def test_alternating_tasks_take_turns_by_episode_and_only_the_acting_head_learns():
    trainer = alternating()
    step = jax.jit(trainer.step)
    runner = trainer.init(jax.random.key(0))
    turns, trained, handed_over = [], 0, 0
    for _ in range(200):
        before = runner
        runner, (_, updated) = step(before)
        # The task trained in this step's update: the one whose turn it is once this step's
        # episodes are counted (``step`` passes the turn before ``learn``, which trains
        # ``acting(runner)``). So on the step an episode ends, the update trains the next
        # task's head, from its own buffer, and leaves the head of the task that acted alone.
        turn = int(runner.acting_task)
        other = 1 - turn
        acted = int(before.acting_task)
        idle = 1 - acted
        turns.append(acted)
        # Only the acting task stepped: the other's environment and buffer are untouched.
        chex.assert_trees_all_equal(
            task_slice(before.env_state, idle), task_slice(runner.env_state, idle)
        )
        assert int(runner.buffer.size[idle]) == int(before.buffer.size[idle])
        ended = int(runner.episodes[acted]) > int(before.episodes[acted])
        assert turn == (1 - acted if ended else acted)  # the turn passes at an episode's end
        if bool(updated):
            trained += 1
            handed_over += turn != acted
            old, new = before.params["params"], runner.params["params"]
            chex.assert_trees_all_equal(head_params(old, other), head_params(new, other))
            assert any(
                bool(jnp.any(a != b))
                for a, b in zip(
                    jax.tree.leaves(head_params(old, turn)),
                    jax.tree.leaves(head_params(new, turn)),
                    strict=True,
                )
            )
    switches = np.flatnonzero(np.diff(turns))
    assert len(switches) >= 4 and trained > 150
    assert handed_over >= 4  # the hand-over's update (above) happened, and was checked
    np.testing.assert_array_equal(np.asarray(runner.env_steps).sum(), 200)


def test_alternating_needs_one_environment_per_task_and_a_known_schedule():
    with pytest.raises(ValueError, match="num_envs.*schedule='alternate'"):
        small_deep(schedule="alternate", num_envs=2)
    with pytest.raises(ValueError, match="schedule must be one of"):
        small_deep(schedule="round-robin")
    with pytest.raises(ValueError, match="worst_model_rate"):
        small_deep(worst_model_rate=1.5)
    with pytest.raises(ValueError, match="acting_model"):
        small_deep(acting_model=-1)
