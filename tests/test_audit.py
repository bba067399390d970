"""The worst-model audit: the search against known minima and dense grids, its budget and
determinism, and eval_sweep.py --attack's outputs and refusals (nothing written)."""

import csv
import dataclasses
import itertools
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eval_sweep
import train
from robust_options import audit, envs
from robust_options.algorithm import Algorithm
from robust_options.audit import protocol
from robust_options.audit.box_search import _draws
from robust_options.envs import boxes, sets

BOX_3D = boxes.box(
    envs.CartPoleParams(), length=(0.5, 5.0), masspole=(0.05, 0.5), force_mag=(5.0, 15.0)
)


def bowl(targets):
    """A score per seed with its minimum 0 at ``targets[seed]`` (unit coordinates)."""

    def score(values):
        unit = np.asarray(BOX_3D.to_unit(values))
        return np.sum((unit - np.asarray(targets)[:, None]) ** 2, axis=-1)

    return score


def test_search_finds_each_seeds_minimum_inside_and_on_a_corner():
    targets = [[0.3, 0.7, 0.55], [1.0, 0.0, 1.0]]  # an interior point, a vertex
    found = audit.search(bowl(targets), BOX_3D, 2, 320, jax.random.key(0))
    # Half the budget explores, so CMA-ES refines for 5 generations: to within the
    # shortlist's spacing, finer than the search's noise on returns resolves.
    np.testing.assert_allclose(BOX_3D.to_unit(found.worst), targets, atol=audit.SHORTLIST_SPACING)
    assert found.worst_score[0] < 3e-3
    # A vertex is found exactly (the vertices are explored first); its score is 0 up to
    # the float32 rounding of the values scored.
    np.testing.assert_array_equal(found.unit[1, np.argmin(found.scores[1])], targets[1])
    assert found.worst_score[1] < 1e-12
    # After each batch: the evaluations so far and the lowest score among them, per seed.
    for p in found.progress:
        np.testing.assert_array_equal(p[:, 1], found.scores[:, : int(p[0, 0])].min(axis=1))
    batch = audit.STARTS * audit.POPULATION
    assert [int(p[0, 0]) for p in found.progress] == list(range(batch, 321, batch))
    # The history holds every model scored, and its minimum is the one reported.
    assert found.unit.shape == (2, 320, 3) and found.scores.shape == (2, 320)
    np.testing.assert_array_equal(found.scores.min(axis=1), found.worst_score)
    np.testing.assert_allclose(
        bowl(targets)(BOX_3D.from_unit(found.unit)), found.scores, rtol=0, atol=1e-5
    )
    # Each seed's score is its own: the same targets swapped give the results swapped.
    swapped = audit.search(bowl(targets[::-1]), BOX_3D, 2, 320, jax.random.key(0)).worst_score
    assert swapped[1] < 3e-3 and swapped[0] < 1e-12


@pytest.mark.parametrize("budget", [1, 2, 31, 33, 100])
def test_the_budget_is_spent_exactly(budget):
    calls = []

    def score(values):
        calls.append(values.shape)
        return bowl([[0.2, 0.2, 0.2], [0.9, 0.1, 0.5]])(values)

    found = audit.search(score, BOX_3D, 2, budget, jax.random.key(1))
    np.testing.assert_array_equal(found.progress[-1][:, 0], budget)
    assert found.scores.shape == (2, budget) and np.isfinite(found.worst_score).all()
    assert len({shape for shape in calls}) == 1  # one batch shape: one compilation


def test_the_same_key_gives_the_same_search_and_bad_settings_are_refused():
    score = bowl([[0.4, 0.1, 0.9], [0.5, 0.5, 0.5]])
    first = audit.search(score, BOX_3D, 2, 96, jax.random.key(2))
    again = audit.search(score, BOX_3D, 2, 96, jax.random.key(2))
    other = audit.search(score, BOX_3D, 2, 96, jax.random.key(3))
    np.testing.assert_array_equal(first.unit, again.unit)
    assert not np.array_equal(first.unit, other.unit)
    for budget in (0, -5, 2.5, True):
        with pytest.raises(ValueError, match="budget must be an integer >= 1"):
            audit.search(score, BOX_3D, 1, budget, jax.random.key(0))
    with pytest.raises(ValueError, match="population >= 2"):
        audit.search(score, BOX_3D, 1, 10, jax.random.key(0), population=1)


def test_grid_points_are_ten_per_axis_unless_the_budget_is_smaller():
    assert audit.grid_points(boxes.paper_box("CartPole"), 640) == 10
    assert audit.grid_points(BOX_3D, 640) == 6  # 6^3 = 216 <= 640 / 2 < 7^3
    assert audit.grid_points(BOX_3D, 3) == 2


def test_tied_returns_are_nearly_all_one_value_above_the_floor():
    returns = np.array([
        [200.0] * 9 + [150.0],  # 90% at the cap: tied
        [200.0] * 8 + [150.0, 100.0],  # 80%
        [-500.0] * 10,  # all at the floor: no rarer episode can undercut it
        [-120.0] * 10,
    ])  # fmt: skip
    np.testing.assert_array_equal(audit.tied(returns, -500.0, 0.9), [True, False, False, True])
    np.testing.assert_array_equal(audit.tied(returns, -500.0, 0.8), [True, True, False, True])
    assert audit.tied(returns.reshape(2, 2, 10), -500.0, 0.9).shape == (2, 2)
    assert audit.return_floor("Acrobot", boxes.paper_box("Acrobot")) == -500.0
    assert audit.return_floor("CartPole", boxes.paper_box("CartPole")) == 0.0
    short = boxes.Box(envs.AcrobotParams(max_steps_in_episode=200), ("link_mass_1",),
                            np.array([1.0]), np.array([2.0]))  # fmt: skip
    assert audit.return_floor("Acrobot", short) == -200.0


def test_a_stage_larger_than_its_lanes_runs_as_a_deep_queue():
    assert audit.QUEUE_DEPTH == 32
    assert audit.queue_width(200, 256) == 256  # fits: one vmapped loop
    assert audit.queue_width(1024, 256) == 32  # a search batch: 32 episodes per lane
    assert audit.queue_width(2304, 256) == 64 and audit.queue_width(10**5, 64) == 64
    assert audit.queue_width(300, 256) == 8 and audit.queue_width(9, 4) == 1
    assert audit.queue_width(10**4, None) is None
    # A narrowed queue runs the same episodes: a linear policy's returns do not depend on
    # the batch's layout, so they equal the vmapped loop's.
    algorithm, state = feedback_built([[0.3, 0.2, 0.0], [0.05, 0.1, 0.05]])
    box = boxes.paper_box("CartPole")
    values = jnp.tile(jnp.linspace(0.5, 5.0, 6)[:, None], (2, 1, 1))
    keys = jax.random.split(jax.random.key(4), 50)  # 300 episodes per seed: 8 lanes of 256
    queued = audit.returns_fn(algorithm, "CartPole", box, lanes=256)(state, values, keys)
    looped = audit.returns_fn(algorithm, "CartPole", box, lanes=None)(state, values, keys)
    np.testing.assert_array_equal(queued, looped)


def fake_returns(key, episodes):
    """Returns that know each episode's place in ``split(key, episodes)``: models at
    values >= 0.5 score 200 but 0 in the stream's last episode (a rare failure, in its
    second half), models below 0.1 the floor 0, the others their episode's place."""
    stream = [tuple(k) for k in np.asarray(jax.random.key_data(jax.random.split(key, episodes)))]
    calls = []

    def returns(state, values, keys):
        del state
        calls.append((values.shape, len(keys)))
        place = np.array([stream.index(tuple(k)) for k in np.asarray(jax.random.key_data(keys))])
        v = np.asarray(values)[..., :1]
        out = np.where(v >= 0.5, np.where(place == episodes - 1, 0.0, 200.0), place + 0.0 * v)
        return np.where(v < 0.1, 0.0, out)

    return returns, calls


def test_each_stage_halves_where_returns_vary_and_scores_tied_models_whole():
    key, n = jax.random.key(7), 8
    values = np.array([[[0.7], [0.3], [0.05], [0.9]], [[0.2], [0.2], [0.6], [0.2]]])
    returns, calls = fake_returns(key, n)
    counts = {}
    score = audit.stage_scorer(returns, None, 0.0, 0.9, counts)
    means, scored = score("validation", values, key, n)
    whole = 200.0 * (n - 1) / n  # the tied models' rare failure, seen
    first_half = np.mean(np.arange(n // 2))  # the varying models' first 4 places
    np.testing.assert_allclose(means, [[whole, first_half, 0.0, whole],
                                       [first_half, first_half, whole, first_half]])  # fmt: skip
    np.testing.assert_array_equal(scored, [[n, n // 2, n // 2, n], [n // 2, n // 2, n, n // 2]])
    # The second half scores only the tied models, padded to a power of two (2 here).
    assert calls == [((2, 4, 1), n // 2), ((2, 2, 1), n // 2)]
    assert counts == {"validation": audit.StageCount(8, 3, 8 * 4 + 3 * 4)}
    score("validation", values, key, n)  # a stage's work adds up
    assert counts["validation"] == audit.StageCount(16, 6, 2 * 44)
    # tie_mass=None: every model on every episode, in one call.
    returns, calls = fake_returns(key, n)
    means, scored = audit.stage_scorer(returns, None, 0.0, None, {})("search", values, key, n)
    np.testing.assert_allclose(means[1, 0], np.mean(np.arange(n)))
    assert (scored == n).all() and calls == [((2, 4, 1), n)]


def test_the_race_pools_each_finalist_over_the_episodes_it_was_scored_on():
    # Finalists are the worst 2 of 3 on validation; a tied model's pooled mean counts its
    # 8 + 4 episodes, a varying one's 4 + 2.
    keys = audit.audit_keys(0)
    values = np.array([[[0.7], [0.3], [0.9]]])

    def score(stage, v, key, n):
        returns, _ = fake_returns(key, n)
        return audit.stage_scorer(returns, None, 0.0, 0.9, {})(stage, v, key, n)

    chosen, pooled, raced = protocol._race(score, values, keys, 2, 8, 4)
    assert raced == 2 and chosen.tolist() == [1]  # the varying model: mean 1.5 < 175
    varying = (np.mean(np.arange(4)) * 4 + np.mean(np.arange(2)) * 2) / 6
    np.testing.assert_allclose(pooled, [varying])


def feedback_built(gains):
    """A fake run whose seeds are linear feedback policies (gains on theta_dot, x_dot, x)."""

    def policy(state, task):
        del task
        return lambda key, obs: (obs[2] + state @ obs[jnp.array([3, 1, 0])] > 0).astype(jnp.int32)

    model_sets = {"CartPole": sets.paper_set("CartPole")}
    fake = Algorithm(None, model_sets, lambda k, hp: None, lambda s: (s, {}), 1, policy=policy)
    return fake, jnp.asarray(gains)


def test_1d_audit_is_as_bad_as_a_dense_grid():
    # Two policies whose returns over the pole's half-length have interior minima (near
    # 1.5 m and near 0.9 m). The dense grid's worst is chosen as the audit's is, on the
    # search's episodes, and both are measured on the same fresh episodes.
    algorithm, state = feedback_built([[0.3, 0.2, 0.0], [0.05, 0.1, 0.05]])
    box = boxes.paper_box("CartPole")
    result = audit.audit_run(
        algorithm, state, "CartPole", box, budget=64, search_episodes=8, fresh_episodes=32, seed=0
    )
    keys = audit.audit_keys(0)
    dense = np.tile(np.linspace(0.5, 5.0, 100)[:, None], (2, 1, 1))
    returns = audit.returns_fn(algorithm, "CartPole", box)
    on_search = np.asarray(returns(state, dense, jax.random.split(keys.search, 8))).mean(axis=2)
    picked = dense[[0, 1], np.argmin(on_search, axis=1)]
    found = np.array([[s.worst["length"]] for s in result.seeds])
    both = np.stack([found, picked], axis=1)  # per seed: the audit's model, the dense worst
    fresh = np.asarray(returns(state, both, jax.random.split(keys.fresh, 32))).mean(axis=2)
    for s, seed_audit in enumerate(result.seeds):
        assert seed_audit.evaluations == 64
        assert seed_audit.fresh_ci[0] <= seed_audit.fresh_return <= seed_audit.fresh_ci[1]
        # The model reported is the model evaluated: its fresh mean, recomputed.
        assert seed_audit.fresh_return == pytest.approx(float(fresh[s, 0]), abs=1e-4)
        # Within one return of the dense grid's worst on the same episodes, a margin that
        # most of the range's models miss (the median model by 5 or more).
        assert seed_audit.fresh_return <= fresh[s, 1] + 1.0, (seed_audit, fresh[s, 1])
        assert np.median(on_search[s]) > fresh[s, 1] + 5.0
    assert 0.5 < result.seeds[0].worst["length"] < 5.0  # an interior minimum, found
    again = audit.audit_run(
        algorithm, state, "CartPole", box, budget=64, search_episodes=8, fresh_episodes=32, seed=0
    )
    assert [s.worst for s in again.seeds] == [s.worst for s in result.seeds]
    fig = audit.progress_figure({"feedback": result}, (0.0, 200.0))
    assert fig.axes[0].get_ylim() == (0.0, 200.0)


def decoy_returns(seed, search_episodes):
    """A fake ``returns_fn`` whose worst model is known in closed form, and a function of
    each episode's key added to every model's return in it (common random numbers).

    Per seed, returns over the pole's length are a bowl with its minimum 100 at
    ``TRUE[seed]``; on the search's episodes only (``split(audit_keys(seed).search,
    search_episodes)``) a narrow dip at ``DECOY[seed]`` undercuts it by up to 60: the
    search's noise singling out a lucky model, which no later stage's episodes repeat."""
    search_keys = np.asarray(
        jax.random.key_data(jax.random.split(audit.audit_keys(seed).search, search_episodes))
    )
    searched = {tuple(k) for k in search_keys}

    def returns(state, values, keys):
        del state
        data = np.asarray(jax.random.key_data(keys))
        noise = (data[:, -1] % 7).astype(np.float64) - 3.0  # (episodes,), the same per model
        in_search = np.array([tuple(k) in searched for k in data])
        return base(values)[..., None] + noise + np.where(in_search, dip(values)[..., None], 0.0)

    return returns


TRUE, DECOY = np.array([1.9, 3.7]), np.array([4.2, 1.1])


def base(values):
    """``(seeds, models)`` returns without episode noise: each seed's bowl over length."""
    v = np.asarray(values, np.float64)[..., 0]
    return 100.0 + 40.0 * ((v - TRUE[:, None]) / 4.5) ** 2


def dip(values):
    """``(seeds, models)``: the search episodes' dip, 60 deep at the decoy, 0.3 m wide."""
    v = np.asarray(values, np.float64)[..., 0]
    return -60.0 * np.maximum(0.0, 1.0 - np.abs(v - DECOY[:, None]) / 0.3)


def noise_mean(key, episodes):
    """The fake's mean episode offset over ``split(key, episodes)``."""
    data = np.asarray(jax.random.key_data(jax.random.split(key, episodes)))
    return float(np.mean((data[:, -1] % 7).astype(np.float64) - 3.0))


def test_the_model_reported_is_the_worst_on_episodes_the_search_did_not_see(monkeypatch):
    # The search's own minimum is a decoy, deep on its episodes only; the audit must report
    # the true worst (the bowl's minimum), with each return its stage's in closed form.
    algorithm, state = feedback_built([[0.3, 0.2, 0.0], [0.05, 0.1, 0.05]])
    box = boxes.paper_box("CartPole")
    monkeypatch.setattr(protocol, "returns_fn", lambda *args: decoy_returns(3, 4))
    result = audit.audit_run(
        algorithm, state, "CartPole", box, budget=64, search_episodes=4, fresh_episodes=16,
        shortlist=5, validation_episodes=12, finalists=2, final_episodes=20, tie_mass=None,
        seed=3,
    )  # fmt: skip
    keys = audit.audit_keys(3)
    on_search = noise_mean(keys.search, 4)
    pooled = (12 * noise_mean(keys.validation, 12) + 20 * noise_mean(keys.final, 20)) / 32
    on_fresh = noise_mean(keys.fresh, 16)
    grid = np.tile(np.linspace(0.5, 5.0, 10, dtype=np.float32)[:, None], (2, 1, 1))
    grid_scores = base(grid) + dip(grid) + on_search
    for s, seed_audit in enumerate(result.seeds):
        worst = np.full((2, 1, 1), seed_audit.worst["length"])
        assert abs(seed_audit.worst["length"] - TRUE[s]) < 0.15, seed_audit.worst
        true_worst = base(worst)[s, 0]
        assert true_worst < 100.1  # the bowl's bottom, not merely its basin
        # Each stage's return is the chosen model's mean on that stage's episodes.
        assert seed_audit.search_return == pytest.approx(true_worst + on_search, abs=1e-4)
        assert seed_audit.validation_return == pytest.approx(true_worst + pooled, abs=1e-4)
        assert seed_audit.fresh_return == pytest.approx(true_worst + on_fresh, abs=1e-4)
        # The search itself found the decoy: its best lies below the bowl's minimum.
        assert seed_audit.progress[-1, 1] < 100.0 + on_search - 10.0
        # The comparison grid (10 points, ends included) and its worst, in closed form:
        # the grid point nearest the decoy.
        g = int(np.argmin(grid_scores[s]))
        assert abs(grid[s, g, 0] - DECOY[s]) < 0.3
        assert seed_audit.grid_worst["length"] == pytest.approx(float(grid[s, g, 0]), abs=1e-6)
        assert seed_audit.grid_search_return == pytest.approx(grid_scores[s, g], abs=1e-4)
        grid_fresh = base(grid)[s, g] + on_fresh
        assert seed_audit.grid_fresh_return == pytest.approx(grid_fresh, abs=1e-4)
    assert result.shortlist == 5 and result.finalists == 2
    # Every model on every episode (tie_mass=None): the search's budget, the shortlist and
    # the grid's worst on validation, the 2 finalists on the final episodes.
    assert result.stages == {
        "search": (2 * 64, 0, 2 * 64 * 4),
        "validation": (2 * 6, 0, 2 * 6 * 12),
        "final": (2 * 2, 0, 2 * 2 * 20),
    }


def test_bad_audit_settings_are_refused():
    algorithm, state = feedback_built([[0.3, 0.2, 0.0], [0.05, 0.1, 0.05]])
    box = boxes.paper_box("CartPole")
    for lanes in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match=f"lanes must be an integer >= 1 or None, got {lanes}"):
            audit.audit_run(algorithm, state, "CartPole", box, budget=8, lanes=lanes)
    for devices in (0, 99, 1.5):
        with pytest.raises(ValueError, match=f"devices must be an integer in .*got {devices}"):
            audit.audit_run(algorithm, state, "CartPole", box, budget=8, devices=devices)
    for tie_mass in (0, 1.5, True):
        with pytest.raises(ValueError, match=f"tie_mass must be in .*got {tie_mass}"):
            audit.audit_run(algorithm, state, "CartPole", box, budget=8, tie_mass=tie_mass)
    for name in ("search_episodes", "fresh_episodes", "shortlist", "finalists"):
        with pytest.raises(ValueError, match=f"{name} must be >= 1, got 0"):
            audit.audit_run(algorithm, state, "CartPole", box, budget=8, **{name: 0})
    with pytest.raises(ValueError, match="not 'Acrobot'"):
        audit.audit_run(algorithm, state, "Acrobot", boxes.paper_box("Acrobot"), budget=8)


@pytest.mark.two_devices
def test_the_audit_split_over_devices_is_the_same_audit():
    # A linear policy's actions do not depend on how a batch is laid out, so the same
    # episodes give the same returns: one device and two find, choose and report alike.
    algorithm, state = feedback_built([[0.3, 0.2, 0.0], [0.05, 0.1, 0.05]])
    box = boxes.paper_box("CartPole")
    settings = dict(budget=24, search_episodes=4, fresh_episodes=8, validation_episodes=6,
                    final_episodes=6, lanes=5)  # fmt: skip
    one = audit.audit_run(algorithm, state, "CartPole", box, devices=1, **settings)
    split = audit.audit_run(algorithm, state, "CartPole", box, devices=2, **settings)
    assert (one.devices, split.devices) == (1, 2)
    arrays = ("progress", "searched", "searched_returns")
    for a, b in zip(one.seeds, split.seeds, strict=True):
        assert a == dataclasses.replace(b, **{name: getattr(a, name) for name in arrays})
        for name in arrays:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert audit.default_devices(None) == jax.device_count()
    assert audit.default_devices(2) == min(2, jax.device_count())


def test_a_narrow_dip_at_a_grid_point_is_found_from_the_grid():
    # A score flat everywhere but in a small ball around a 3^3 grid point off the
    # vertices: uniform draws and the vertices almost never land in it; the grid does.
    dip = np.array([0.5, 1.0, 0.0])

    def score(values):
        unit = np.asarray(BOX_3D.to_unit(values))
        return -np.maximum(0.0, 1.0 - np.max(np.abs(unit - dip), axis=-1) / 0.03)

    grid = np.array(list(itertools.product((0.0, 0.5, 1.0), repeat=3)))
    with_grid = audit.search(score, BOX_3D, 2, 96, jax.random.key(4), first=grid)
    np.testing.assert_allclose(with_grid.worst_score, [-1.0, -1.0], rtol=0, atol=1e-6)
    best = np.argmin(with_grid.scores, axis=1)
    np.testing.assert_array_equal(with_grid.unit[[0, 1], best], [dip, dip])  # the grid point
    without = audit.search(score, BOX_3D, 2, 96, jax.random.key(4))
    assert (without.worst_score > -0.5).all()  # the dip missed: what the grid is for


def test_the_draws_put_half_the_mass_on_the_faces_and_none_on_the_vertices():
    keys = jax.random.split(jax.random.key(6), 2)
    unit = np.asarray(_draws(4096, 4)(keys, 0))
    on_end = (unit == 0.0) | (unit == 1.0)
    # Each coordinate snaps with probability 1/2, unless all four would (1/16): a vertex.
    np.testing.assert_allclose(on_end.mean(), 0.5 - 1 / 16, atol=0.01)
    assert not on_end.all(axis=2).any()
    np.testing.assert_allclose(unit[on_end].mean(), 0.5, atol=0.02)  # both ends alike
    inside = unit[~on_end]
    np.testing.assert_allclose(np.histogram(inside, bins=4, range=(0, 1))[0] / inside.size,
                               0.25, atol=0.01)  # fmt: skip
    assert not np.array_equal(unit[0], unit[1])  # each seed its own draws
    np.testing.assert_array_equal(unit, np.asarray(_draws(4096, 4)(keys, 0)))
    line = np.asarray(_draws(4096, 1)(keys, 0))  # in 1-D the ends are the vertices
    assert ((line > 0) & (line < 1)).all()


def test_the_cma_instances_alternate_a_local_and_a_wider_step():
    centre = np.full(3, 0.5)
    batch, budget = audit.STARTS * audit.POPULATION, 320
    explored = round(audit.EXPLORE * budget / batch) * batch
    found = audit.search(bowl([centre]), BOX_3D, 1, budget, jax.random.key(5))
    starts = found.unit[0, audit.best_distinct(found.unit[:, :explored], found.scores[:, :explored],
                                               audit.STARTS, audit.STARTS_SPACING)[0]]  # fmt: skip
    # CMA-ES's first generation, instance by instance
    first = found.unit[0, explored : explored + batch].reshape(audit.STARTS, audit.POPULATION, 3)
    spread = np.sqrt(np.mean((first - starts[:, None]) ** 2, axis=(1, 2)))  # ~ each step
    expected = np.resize(audit.STEPS, audit.STARTS)
    np.testing.assert_allclose(spread, expected, rtol=0.5)
    assert spread[1::2].min() > 1.5 * spread[0::2].max()


def test_best_distinct_keeps_apart_and_fills_when_too_few_are():
    unit = np.array([[[0.50], [0.52], [0.10], [0.90], [0.11]]])
    scores = np.array([[1.0, 0.0, 3.0, 2.0, 2.5]])
    np.testing.assert_array_equal(audit.best_distinct(unit, scores, 3, 0.05), [[1, 3, 4]])
    # At 0.4 only 0.11 is far enough from 0.52; the best of the rest fills the place.
    np.testing.assert_array_equal(audit.best_distinct(unit, scores, 3, 0.4), [[1, 4, 0]])
    # More places than points: the rest repeat.
    np.testing.assert_array_equal(audit.best_distinct(unit[:, :2], scores[:, :2], 3, 0.05),
                                  [[1, 0, 0]])  # fmt: skip


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "asap"
    flags = "--algo asap --seeds 2 --max-steps 2000 --chunk-steps 2000 --eval-episodes 0"
    assert train.main([*flags.split(), "--out", str(out)]) == 0
    return out


ATTACK = ["--attack", "CartPole:length=0.5~5,masspole=0.05~0.5", "--budget", "40",
          "--search-episodes", "2", "--validation-episodes", "3", "--final-episodes", "5",
          "--episodes", "4", "--lanes", "3"]  # fmt: skip


def markdown_rows(text):
    """Every row of the Markdown tables in ``text`` (rules left out), its cells stripped."""
    lines = [line.strip() for line in text.splitlines() if line.startswith("|")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    return [row for row in cells if not all(set(c) <= {"-"} for c in row)]


def test_attack_writes_rows_json_a_table_and_figures_and_refuses_to_overwrite(
    tiny_run, tmp_path, capsys
):
    out = tmp_path / "audit"
    assert eval_sweep.main([str(tiny_run), *ATTACK, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    with open(out / "audit.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    # The table, printed last for the run and in audit.md: per seed the model found, its
    # fresh return and interval, and the grid's worst's, as the CSV has them.
    header = ["seed", "length [m]", "masspole [kg]", "fresh return", "95% interval",
              "grid's worst", "its interval"]  # fmt: skip
    one = lambda r, name: f"{float(r[name]):.1f}"  # a return, an interval's end
    both = lambda r, name: f"{one(r, name + '_low')} to {one(r, name + '_high')}"
    want = [header] + [
        [r["seed"], f"{float(r['worst_length']):.4g}", f"{float(r['worst_masspole']):.4g}",
         one(r, "fresh_return"), both(r, "fresh_ci"), one(r, "grid_fresh_return"),
         both(r, "grid_fresh_ci")]
        for r in rows
    ]  # fmt: skip
    summary = (out / "audit.md").read_text()
    assert markdown_rows(summary) == want
    assert "## CartPole" in summary and "### asap" in summary and "4 fresh episodes" in summary
    table = printed[printed.index("asap on CartPole: the model found per seed") :]
    assert markdown_rows(table) == want and "](audit_CartPole_models.png)" in summary
    assert (out / "audit_CartPole_models.png").stat().st_size > 0
    assert [r["seed"] for r in rows] == ["0", "1"]
    assert {r["agent"] for r in rows} == {"asap"} and {r["evaluations"] for r in rows} == {"40"}
    for r in rows:
        assert 0.5 <= float(r["worst_length"]) <= 5.0
        assert 0.05 <= float(r["worst_masspole"]) <= 0.5
        assert float(r["fresh_ci_low"]) <= float(r["fresh_return"]) <= float(r["fresh_ci_high"])
        assert int(r["shortlist"]) == audit.SHORTLIST and r["validation_episodes"] == "3"
        assert int(r["finalists"]) == audit.FINALISTS and r["final_episodes"] == "5"
        assert r["lanes"] == "3" and r["devices"] == str(min(3, jax.device_count()))
    saved = json.loads((out / "audit.json").read_text())["audits"][0]
    assert saved["lanes"] == 3 and saved["devices"] == min(3, jax.device_count())
    box = boxes.box_from_dict(saved["box"])
    assert box.bounds == {"length": (0.5, 5.0), "masspole": (0.05, 0.5)}
    assert saved["seeds"][1]["progress"][-1][0] == 40
    assert saved["tie_mass"] is None and rows[0]["tie_mass"] == ""
    search = saved["stages"]["search"]
    # The search scores whole batches of STARTS * POPULATION = 32 models: 40 in 2 per seed.
    assert search == {"models": 2 * 64, "whole": 0, "episodes": 2 * 64 * 2}
    assert (out / "audit_CartPole.png").stat().st_size > 0
    before = (out / "audit.csv").read_bytes()
    assert eval_sweep.main([str(tiny_run), *ATTACK, "--out", str(out)]) == 2
    assert (out / "audit.csv").read_bytes() == before
    halved = tmp_path / "halved"
    assert eval_sweep.main([str(tiny_run), *ATTACK, "--halve", "--out", str(halved)]) == 0
    saved = json.loads((halved / "audit.json").read_text())["audits"][0]
    assert saved["tie_mass"] == audit.TIE_MASS
    # Halved, the first half of 2 episodes is 1, and one return is all one value: every
    # model with a return above the floor (CartPole's 0: every one) is tied, and gets both.
    assert saved["stages"]["search"] == {"models": 2 * 64, "whole": 2 * 64, "episodes": 2 * 64 * 2}


@pytest.mark.parametrize(
    ("attack", "message"),
    [
        ("CartPole:lenght=0.5~5", "no traced field 'lenght'"),
        ("CartPole:masspole=-0.1~0.5", "masspole must be > 0"),
        ("CartPole:length=5~0.5", "range of 'length' must be finite with low < high"),
        ("CartPole:length=1~1", "range of 'length' must be finite with low < high"),
        ("CartPole:length=1:2:3", "must look like 'field=lo~hi'"),  # a grid, not a box
        ("Acrobot:link_mass_1=1~5", "no run learned a task of the boxes"),
    ],
)
def test_bad_boxes_fail_clearly_and_write_nothing(tiny_run, tmp_path, capsys, attack, message):
    out = tmp_path / "never"
    assert eval_sweep.main([str(tiny_run), "--attack", attack, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and not [p for p in os.listdir(tmp_path) if p.startswith(".audit-")]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--budget", "0"], "--budget must be >= 1"),
        (["--budget", "-3"], "--budget must be >= 1"),
        (["--search-episodes", "0"], "--search-episodes must be >= 1"),
        (["--validation-episodes", "0"], "--validation-episodes must be >= 1"),
        (["--final-episodes", "0"], "--final-episodes must be >= 1"),
        (["--lanes", "0"], "--lanes must be >= 1"),
        (["--devices", "0"], "--devices: devices must be an integer in [1, "),
        (["--devices", "99"], "--devices: devices must be an integer in [1, "),
    ],
)
def test_bad_budgets_fail_before_any_work(tiny_run, tmp_path, capsys, extra, message):
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as exit_:
        eval_sweep.main(
            [str(tiny_run), "--attack", "CartPole:length=1~2", *extra, "--out", str(out)]
        )
    assert exit_.value.code == 2 and message in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(SystemExit):
        eval_sweep.main([str(tiny_run), "--budget", "10", "--out", str(out)])  # no --attack
    assert "belong to --attack" in capsys.readouterr().err
    for flag in ("--validation-episodes", "--final-episodes", "--lanes", "--devices"):
        with pytest.raises(SystemExit):
            eval_sweep.main([str(tiny_run), flag, "10", "--out", str(out)])
        assert "belong to --attack" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        eval_sweep.main([str(tiny_run), "--halve", "--out", str(out)])
    assert "belong to --attack" in capsys.readouterr().err


def test_a_run_without_saved_policies_fails_clearly(tiny_run, tmp_path, capsys):
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(tiny_run / "config.json", bare / "config.json")
    out = tmp_path / "never"
    assert eval_sweep.main([str(bare), "--attack", "CartPole:length=1~2", "--out", str(out)]) == 2
    assert "has no checkpoint yet" in capsys.readouterr().err
    assert not out.exists()
