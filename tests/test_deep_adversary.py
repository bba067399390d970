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
from robust_options import algorithms
from robust_options.envs.boxes import face_biased_units
from robust_options.evaluate import evaluate_grid
from robust_options.qlearning import acting, adversary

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
    assert runner.found_unit.shape == (1, 8, 2)  # (5 chunks - 1) x 2 found, 2 fields
    before = runner
    for n in range(5):
        runner, _ = chunk(before)
        count, old = int(runner.found_count[0]), int(before.found_count[0])
        assert count == 2 * n  # none before the first chunk, 2 before each later one
        np.testing.assert_array_equal(runner.found_unit[0, :old], before.found_unit[0, :old])
        assert np.all((runner.found_unit >= 0) & (runner.found_unit <= 1))
        assert not np.any(runner.found_unit[0, count:])  # the rest still empty
        before = runner
    assert len({tuple(u) for u in np.asarray(runner.found_unit[0])}) == 8


def test_the_search_adds_the_candidates_of_lowest_greedy_return():
    trainer = adversary_agent(adversary_candidates=16, adversary_found=3)
    agent = trainer.agent
    runner, _ = jax.jit(trainer.run_chunk)(jax.jit(trainer.init)(jax.random.key(1)))
    made, key = acting.drawn_box(agent, 0), jax.random.key(4)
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
    trainer = adversary_agent(worst_model_rate=rate)
    runner = jax.jit(trainer.init)(jax.random.key(0))
    found = jnp.array([[0.1, 0.9], [0.7, 0.2], [0.3, 0.3]])
    runner = runner.replace(found_unit=runner.found_unit.at[0, :3].set(found),
                            found_count=jnp.array([3]))  # fmt: skip
    agent, n = trainer.agent, 4

    def draws(key):
        model = jnp.full((n,), acting.AT_DRAW, jnp.int32)
        unit = acting.draw_units(agent, key)
        return acting.found_draws(agent, key, model, unit, runner)[1]

    units = np.asarray(jax.vmap(draws)(jax.random.split(jax.random.key(2), 256))).reshape(-1, 2)
    at_found = (units[:, None, :] == np.asarray(found)[None]).all(-1)  # (draws, 3)
    got = at_found.any(1).mean()
    if share is None:
        assert 0.4 < got < 0.6
        assert at_found.sum(0).min() > 0.2 * at_found.sum()  # each found model drawn
    else:
        assert got == share
    empty = runner.replace(found_count=jnp.array([0]))  # nothing found yet: as drawn
    key = jax.random.key(3)
    drawn = acting.draw_units(agent, key)
    model, unit = acting.found_draws(agent, key, jnp.zeros(n, jnp.int32), drawn, empty)
    np.testing.assert_array_equal(unit, drawn)
    assert not np.any(np.asarray(model) == acting.AT_DRAW)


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
    assert resumed.found_count.tolist() == [[4], [4]]
    is_key = lambda x: jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
    plain = lambda t: jax.tree.map(lambda x: jax.random.key_data(x) if is_key(x) else x, t)
    chex.assert_trees_all_equal(plain(resumed), plain(expected))
