"""The in-training adversary (IWOCS): before each chunk a search of the box against the
current greedy policy adds its worst models to a growing set the worst share acts in."""

import shutil

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of, small_deep

import train
from robust_options import algorithms, nature
from robust_options.envs.boxes import face_biased_units
from robust_options.evaluate import evaluate_grid
from robust_options.qlearning import adversary

BOX = "CartPole:length=0.5~5,masspole=0.05~0.5"


def adversary_agent(**changes):
    """dr-worst on CartPole over :data:`BOX`, 4 environments, a small adversary."""
    config = dict(algo="dr-worst", uncertainty=(BOX,), num_envs=4, hidden_size=16,
                  max_steps=200, chunk_steps=40, adversary_found=2, adversary_candidates=8,
                  adversary_episodes=3)  # fmt: skip
    return agent_of(small_deep(**{**config, **changes}))


def test_the_found_set_only_grows_and_only_with_models_of_the_box():
    trainer = adversary_agent()
    chunk = jax.jit(trainer.run_chunk)
    runner = jax.jit(trainer.init)(jax.random.key(0))
    assert trainer.agent.natures[0].found == 8  # (5 chunks - 1) x 2 found
    assert runner.nature[0].found_unit.shape == (8, 2)  # its rows, 2 fields
    before = runner.nature[0]
    for n in range(5):
        runner, _ = chunk(runner)
        after = runner.nature[0]
        count, old = int(after.found_count), int(before.found_count)
        assert count == 2 * n  # none before the first chunk, 2 before each later one
        np.testing.assert_array_equal(after.found_unit[:old], before.found_unit[:old])
        assert np.all((after.found_unit >= 0) & (after.found_unit <= 1))
        assert not np.any(after.found_unit[count:])  # the rest still empty
        before = after
    assert len({tuple(u) for u in np.asarray(before.found_unit)}) == 8


def test_the_search_adds_the_candidates_of_lowest_greedy_return():
    trainer = adversary_agent(adversary_candidates=16, adversary_found=3)
    agent = trainer.agent
    runner, _ = jax.jit(trainer.run_chunk)(jax.jit(trainer.init)(jax.random.key(1)))
    made, key = agent.natures[0].box, jax.random.key(4)
    found, means = adversary.worst_candidates(agent, runner.params, 0, made, key)
    # brute force: every candidate on its own, on the same episodes
    unit_key, episode_key = jax.random.split(key)
    candidates = face_biased_units(unit_key, 16, 2)
    policy = agent.greedy_policy(runner.params, 0)
    alone = jax.jit(
        lambda u: evaluate_grid(agent.envs[0], policy, made.at_unit(u[None]), episode_key, 3)[0]
    )
    each = [alone(u).mean() for u in candidates]
    worst = np.argsort(np.asarray(each), kind="stable")[:3]
    np.testing.assert_allclose(means, np.asarray(each)[worst])
    np.testing.assert_array_equal(found, candidates[worst])
    assert np.ptp(np.asarray(each)) > 0  # the candidates' returns differ
    assert np.any(candidates == 0) or np.any(candidates == 1)  # some lie on the faces


@pytest.mark.parametrize(("rate", "share"), [(0.0, 0.0), (1.0, 1.0), (0.5, None)])
def test_the_worst_share_acts_at_found_models_at_its_rate(rate, share):
    agent = adversary_agent(worst_model_rate=rate).agent
    (task,), hp = agent.natures, agent.config.hyperparams()
    state = jax.jit(lambda key: nature.start(task, key, hp))(jax.random.key(0))  # room for 8
    found = jnp.array([[0.1, 0.9], [0.7, 0.2], [0.3, 0.3]])
    state = state.replace(found_unit=state.found_unit.at[:3].set(found), found_count=jnp.int32(3))
    draws = jax.jit(jax.vmap(lambda key: nature.draw(task, state, key, hp)))
    drawn = draws(jax.random.split(jax.random.key(2), 256))  # 256 x 4 environments
    units, index = np.asarray(drawn.unit).reshape(-1, 2), np.asarray(drawn.index).ravel()
    at_found = (units[:, None, :] == np.asarray(found)[None]).all(-1)  # (draws, 3)
    got = at_found.any(1).mean()
    if share is None:
        assert 0.4 < got < 0.6
        assert at_found.sum(0).min() > 0.2 * at_found.sum()  # each found model drawn
    else:
        assert got == share
    assert (index == nature.DRAWN).all()  # found or drawn in the box: never a held point
    lengths = np.asarray(drawn.params.length).ravel()  # each acts in the model of its unit
    np.testing.assert_allclose(lengths, 0.5 + 4.5 * units[:, 0], rtol=1e-6)
    # nothing found yet: the draw of the same nature without an adversary (its worst
    # share at the worst held point)
    key, empty = jax.random.key(3), state.replace(found_count=jnp.int32(0))
    plain = nature.Nature.of(task.kind, task.models, task.num_envs)  # found=0
    draw = lambda t: jax.jit(lambda s: nature.draw(t, s, key, hp))(empty)
    drawn, alone = draw(task), draw(plain)
    for name in ("index", "unit", "params"):
        chex.assert_trees_all_equal(getattr(drawn, name), getattr(alone, name))
    if share is not None:  # the share at the worst held point, the rest in the box
        assert np.mean(np.asarray(drawn.index) != nature.DRAWN) == share


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (dict(algo="dr"), "0 for dr without a box"),
        (dict(uncertainty=()), "0 for dr-worst without a box"),
        (dict(adversary_found=9), "at most adversary_candidates"),
    ],
)
def test_an_adversary_without_a_box_to_search_is_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        adversary_agent(**changes)


def test_an_adversary_run_resumes_bit_for_bit(tmp_path):
    flags = (
        f"--algo dr-worst --uncertainty {BOX} --tasks CartPole --max-steps 120 "
        "--chunk-steps 40 --num-envs 4 --buffer-size 128 --batch-size 8 --learning-starts 20 "
        "--exploration-steps 60 --hidden-size 16 --seeds 2 --eval-episodes 0 "
        "--adversary-found 2 --adversary-candidates 4 --adversary-episodes 2"
    ).split()
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert train.main([*flags, "--out", str(whole)]) == 0
    shutil.copytree(whole, killed)
    shutil.rmtree(killed / "checkpoints" / "3")  # as if killed during the last chunk
    header, *rows = (whole / "metrics.csv").read_text().splitlines(keepends=True)
    chunk = header.rstrip().split(",").index("chunk")
    kept = [r for r in rows if r.split(",")[chunk] != "3"]
    (killed / "metrics.csv").write_text("".join([header, *kept]))
    assert train.main(["--out", str(killed), "--resume", "--eval-episodes", "0"]) == 0
    _, resumed, _ = algorithms.restore(killed)
    _, expected, _ = algorithms.restore(whole)
    assert resumed.nature[0].found_count.tolist() == [4, 4]  # per seed
    is_key = lambda x: jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
    plain = lambda t: jax.tree.map(lambda x: jax.random.key_data(x) if is_key(x) else x, t)
    chex.assert_trees_all_equal(plain(resumed), plain(expected))
