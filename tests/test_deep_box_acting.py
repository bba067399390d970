"""Deep agents acting in a box: each environment's model drawn uniformly from the box at
every reset and held in the runner state's nature, stepped in its own params, and resumed
exactly."""

import itertools
import shutil

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of, small_deep

import eval_sweep
import train
from robust_options import algorithms, nature
from robust_options.envs.boxes import box_of
from robust_options.qlearning import acting

BOX = "CartPole:length=0.5~5,masspole=0.05~0.5"
BOUNDS = {"length": (0.5, 5.0), "masspole": (0.05, 0.5)}
NUM_ENVS = 8


def box_agent(algo="dr", **changes):
    """A CartPole agent of ``algo`` over :data:`BOX`, :data:`NUM_ENVS` environments."""
    config = dict(
        algo=algo,
        uncertainty=(BOX,),
        num_envs=NUM_ENVS,
        hidden_size=16,
        max_steps=200,
        chunk_steps=200,
    )
    return agent_of(small_deep(**{**config, **changes}))


def env_params(state, j):
    """The params environment ``j`` acts in, as its nature ``state`` holds them."""
    return jax.tree.map(lambda x: x[j], state.params)


def collected(trainer, steps, seed=0):
    """The runner state after init and after each of ``steps`` collect steps."""
    agent = trainer.agent
    collect = jax.jit(lambda r, k: acting.collect(agent, r, k, jnp.ones((1,), bool)))
    runner = jax.jit(trainer.init)(jax.random.key(seed))
    states = [runner]
    for key in jax.random.split(jax.random.key(seed + 1), steps):
        states.append(collect(states[-1], key))
    return states


def test_uniform_draws_land_inside_the_box_and_are_not_its_held_points():
    agent = box_agent().agent
    keys = jax.random.split(jax.random.key(0), 64)
    state = jax.jit(jax.vmap(lambda k: start(agent, k)))(keys)  # each environment's, 64 times
    unit = state.unit.reshape(-1, 2)
    assert (np.asarray(state.index) == nature.DRAWN).all()  # every uniform draw is in the box
    params = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), state.params)
    nominal, held = agent.uncertainty[0].nominal, agent.uncertainty[0].values
    for name, (lo, hi) in BOUNDS.items():
        values = np.asarray(getattr(params, name))
        assert values.min() >= np.float32(lo) and values.max() <= np.float32(hi)
        assert values.min() < lo + 0.05 * (hi - lo) and values.max() > hi - 0.05 * (hi - lo)
    for name in ("gravity", "masscart", "force_mag", "tau", "max_steps_in_episode"):
        np.testing.assert_array_equal(getattr(params, name), getattr(nominal, name))
    drawn = np.stack([np.asarray(params.length), np.asarray(params.masspole)], axis=1)
    points = np.stack([held["length"], held["masspole"]], axis=1).astype(np.float32)
    at_held = (np.abs(drawn[:, None] - points[None]).max(-1) < 1e-6).any(1)
    assert len(drawn) == 64 * NUM_ENVS and at_held.sum() == 0
    assert len(np.unique(drawn[:, 0])) == len(drawn)  # continuous: all distinct
    # the episode-static agents' omega of a drawn model is its unit coordinates
    static = box_agent("static-robust-dr").agent
    np.testing.assert_allclose(static.omega(0, params), unit, atol=1e-6)


def start(agent, key):
    """Task 0's nature after its first draw (every held model unvisited)."""
    return nature.start(agent.natures[0], key, agent.config.hyperparams())


@pytest.mark.parametrize(("rate", "held"), [(0.0, 0.0), (1.0, 1.0), (0.5, None)])
def test_the_worst_nature_in_a_box_acts_at_a_held_point_at_its_rate_else_at_a_draw(rate, held):
    agent = box_agent("dr-worst", worst_model_rate=rate).agent
    keys = jax.random.split(jax.random.key(1), 128)
    model = jax.jit(jax.vmap(lambda k: start(agent, k).index))(keys)
    share = float(np.mean(np.asarray(model) != nature.DRAWN))  # 1024 draws
    if held is None:
        assert 0.4 < share < 0.6
    else:
        assert share == held
    assert np.asarray(model).max() < len(agent.uncertainty[0])


def test_each_environment_steps_its_own_drawn_params():
    trainer = box_agent()
    env = trainer.agent.envs[0]
    *_, before, after = collected(trainer, 12)
    n = int(after.buffer.size[0])
    items = jax.tree.map(lambda x: x[0, n - NUM_ENVS : n], after.buffer.data)
    own = [env_params(before.nature[0], j) for j in range(NUM_ENVS)]
    assert len({float(p.length) for p in own}) == NUM_ENVS  # every env a model of its own

    def stepped(j, params):
        state = jax.tree.map(lambda x: x[j], before.env_state)
        _, s_next, reward, terminated, _ = env.step_env(state, items.action[j], params)
        return np.asarray(s_next.physics), float(reward), bool(terminated)

    for j in range(NUM_ENVS):
        np.testing.assert_array_equal(items.state[j], before.env_state.physics[j])
        s_next, reward, terminated = stepped(j, own[j])
        np.testing.assert_allclose(items.next_state[j], s_next, rtol=1e-6, atol=1e-7)
        assert (float(items.reward[j]), bool(items.terminated[j])) == (reward, terminated)
    # a brute force that can tell models apart: another env's params step elsewhere
    others = [stepped(j, own[(j + 1) % NUM_ENVS])[0] for j in range(NUM_ENVS)]
    gaps = np.abs(np.asarray(items.next_state) - np.stack(others)).max(1)
    assert (gaps > 1e-4).all()


@pytest.mark.parametrize("algo", ["dr", "dr-worst"])
def test_an_environments_model_changes_only_when_its_episode_ends(algo):
    states = collected(box_agent(algo), 200)  # 21-27 resets over seeds 0-2
    resets = acted_at_held = 0
    for before, after in itertools.pairwise(states):
        old, new = before.nature[0], after.nature[0]
        ended = np.asarray(after.env_state.time) == 0  # reset: a new episode
        same = np.asarray(new.unit == old.unit).all(1) & np.asarray(new.index == old.index)
        same &= np.asarray(new.params.length == old.params.length)
        np.testing.assert_array_equal(same, ~ended)  # kept within, redrawn at the end
        resets += ended.sum()
        acted_at_held += (ended & (np.asarray(old.index) != nature.DRAWN)).sum()
    final = states[-1]
    assert resets >= 2 * NUM_ENVS and int(final.episodes[0]) == resets
    # only episodes acted at a held point count toward the held points' returns
    assert int(final.nature[0].model_episodes.sum()) == acted_at_held
    assert (acted_at_held == 0) == (algo == "dr")


FLAGS = (
    f"--algo dr --uncertainty {BOX} --tasks CartPole --max-steps 200 --chunk-steps 100 "
    "--num-envs 4 --buffer-size 128 --batch-size 8 --learning-starts 40 "
    "--exploration-steps 100 --hidden-size 16 --seeds 2 --eval-episodes 0"
)


def plain(tree):
    """``tree`` with typed PRNG keys as their raw data, for exact comparisons."""
    is_key = lambda x: jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
    return jax.tree.map(lambda x: jax.random.key_data(x) if is_key(x) else x, tree)


def test_a_box_run_resumes_bit_for_bit_and_sweeps(tmp_path):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert train.main([*FLAGS.split(), "--out", str(whole)]) == 0
    shutil.copytree(whole, killed)
    shutil.rmtree(killed / "checkpoints" / "2")  # as if killed during chunk 2
    header, *rows = (whole / "metrics.csv").read_text().splitlines(keepends=True)
    chunk = header.rstrip().split(",").index("chunk")
    kept = [r for r in rows if r.split(",")[chunk] == "1"]
    assert 0 < len(kept) < len(rows)
    (killed / "metrics.csv").write_text("".join([header, *kept]))
    assert train.main(["--out", str(killed), "--resume", "--eval-episodes", "0"]) == 0
    algorithm, resumed, _ = algorithms.restore(killed)
    _, expected, _ = algorithms.restore(whole)
    assert resumed.nature[0].unit.shape == (2, 4, 2)  # seeds, envs, box fields
    assert box_of(algorithm.sets["CartPole"]) is not None
    chex.assert_trees_all_equal(plain(resumed), plain(expected))  # bit for bit
    assert (killed / "metrics.csv").read_text() == (whole / "metrics.csv").read_text()
    out = tmp_path / "sweep"
    assert eval_sweep.main([str(whole), "--episodes", "2", "--out", str(out)]) == 0
    assert len((out / "sweep.csv").read_text().splitlines()) > 2


def no_box_draws(state, n):
    """Whether a task's nature ``state`` holds no box draws (and no found set) for ``n``
    environments: no unit coordinates at all."""
    return state.unit.shape == (n, 0) and state.found_unit.shape == (0, 0)


def test_finite_sets_and_the_oracle_hold_no_box_draws():
    for algo in ("dr", "dr-worst", "odqn"):
        trainer = agent_of(small_deep(algo=algo, hidden_size=16))
        assert all(task.box is None for task in trainer.agent.natures)
        runner = jax.eval_shape(trainer.init, jax.random.key(0))  # shapes: nothing to run
        n = trainer.agent.config.num_envs
        assert all(no_box_draws(state, n) for state in runner.nature)
    oracle = box_agent("oracle", acting_model=1)  # every env at held point 1 of the box
    assert oracle.agent.natures[0].box is None
    (state,) = jax.jit(oracle.init)(jax.random.key(0)).nature
    assert no_box_draws(state, NUM_ENVS) and (np.asarray(state.index) == 1).all()
    for name, values in oracle.agent.uncertainty[0].values.items():
        np.testing.assert_array_equal(getattr(state.params, name), np.float32(values[1]))
