"""One meaning per metric name in every family (``algorithm.METRICS``), tested on values.

Every registered family trains one chunk of two halves and, from the same seed, two chunks
of one half each: a metric is what its meaning says when the long chunk's value is the
reduction of the short chunks' values that the meaning names (a mean over the chunk is the
mean of the halves' means, a count since the start is the second half's, ...). A metric
that reported its chunk's last iteration where it promises the mean, or counted only the
chunk where it promises "since the start", fails here."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SMALL_DEEP

from robust_options import algorithms
from robust_options.algorithm import METRICS, REQUIRED_METRICS
from robust_options.linear.rollout import NominalStep, episode_metrics

# Per family: an algorithm, its tiny config, and the overrides of one chunk of two halves
# and of two chunks of one half (the same run).
RUNS = {
    "qlearning": (
        "odqn",
        {**SMALL_DEEP, "tasks": ("CartPole", "Acrobot"), "learning_starts": 100},
        {"max_steps": 400, "chunk_steps": 400},
        {"max_steps": 400, "chunk_steps": 200},
    ),
    "actor-critic": (
        "ppo",
        {"tasks": ("CartPole", "Acrobot"), "num_envs": 4, "num_steps": 32, "num_minibatches": 2,
         "num_epochs": 1, "hidden_size": 16, "return_window": 8},
        {"max_steps": 256, "chunk_steps": 256},
        {"max_steps": 256, "chunk_steps": 128},
    ),
    "linear": ("asap", {}, {"max_steps": 400, "chunk_steps": 400},
               {"max_steps": 400, "chunk_steps": 200}),
    "ropi": (
        "ropi",
        {"num_envs": 2, "rollout_steps": 20},
        {"max_steps": 80, "chunk_steps": 80},
        {"max_steps": 80, "chunk_steps": 40},
    ),
}  # fmt: skip
# How a chunk twice as long folds the two halves' values, by each metric's meaning.
LAST = ("env_steps", "episodes", "episode_return", "updates", "epsilon", "done")
MEAN = ("td_error_abs", "value", "entropy", "rpvi_iterations", "grad_norm")
MAX = ("rpvi_residual", "rpvi_contraction")
SUM = ("chunk_episodes", "rpvi_failures")
WEIGHTED = {"loss": "updates", "chunk_return": "chunk_episodes"}  # mean over these
FLAGS = ("nonfinite_loss", "first_nonfinite_step")


def chunks(algo, base, overrides):
    """Every chunk's metrics of one seed (a leading chunk axis), and the tasks."""
    algorithm = algorithms.make_train(algo, {**base, **overrides})
    _, metrics = jax.jit(algorithm.train)(jax.random.key(0))
    return jax.tree.map(np.asarray, metrics), algorithm.tasks


def joined(name, short):
    """What one chunk of both halves reports of ``name``, from the two halves' ``short``."""
    first, second = short[name][0], short[name][1]
    if name in LAST:
        return second
    if name in MEAN:
        return (first + second) / 2
    if name in MAX:
        return np.maximum(first, second)
    if name in SUM:
        return first + second
    if name in WEIGHTED:
        count = short[WEIGHTED[name]]
        if WEIGHTED[name] == "updates":  # cumulative: the halves' own counts
            count = np.stack([count[0], count[1] - count[0]])
        weights = np.where(count > 0, count, 0.0)
        values = np.where(count > 0, short[name], 0.0)
        total = weights.sum(axis=0)
        with np.errstate(invalid="ignore"):
            return np.where(total > 0, (weights * values).sum(axis=0) / total, np.nan)
    if name == "nonfinite_loss":
        return first | second
    return np.where(first >= 0, first, second)  # first_nonfinite_step


def test_every_metric_has_a_meaning_and_a_chunk_reduction():
    declared = {*LAST, *MEAN, *MAX, *SUM, *WEIGHTED, *FLAGS}
    assert declared == set(METRICS), declared ^ set(METRICS)


def test_every_registered_family_is_measured_here():
    assert set(RUNS) == set(algorithms.FAMILIES)


@pytest.mark.parametrize("family", RUNS)
def test_each_metric_means_what_metrics_says(family):
    algo, base, long, short = RUNS[family]
    whole, tasks = chunks(algo, base, long)
    halves, _ = chunks(algo, base, short)
    assert len(next(iter(whole.values()))) == 1 and len(next(iter(halves.values()))) == 2
    assert set(REQUIRED_METRICS) <= set(whole) <= set(METRICS), set(whole) - set(METRICS)
    for name, value in whole.items():
        assert value.shape[1:] in ((), (len(tasks),)), (name, value.shape)
        want = joined(name, halves)
        np.testing.assert_allclose(value[0], want, rtol=2e-5, atol=1e-6, err_msg=name)
    # A chunk's count is a chunk_* name; "episodes" counts since the start.
    if "episodes" in whole:
        assert (halves["episodes"][1] >= halves["episodes"][0]).all()
    assert not whole["nonfinite_loss"].any()


def test_the_linear_chunk_metrics_count_the_chunks_episodes_only():
    done = jnp.array([True, False, True, False, False])
    returns = jnp.array([5.0, 99.0, 7.0, 99.0, 99.0])  # 99: an episode still running
    zeros = jnp.zeros(5)
    batch = NominalStep(zeros, zeros, zeros, zeros, zeros, zeros, done, returns)
    got = episode_metrics(batch)
    assert float(got["chunk_episodes"]) == 2 and float(got["chunk_return"]) == 6.0
    none = episode_metrics(batch.replace(done=jnp.zeros(5, bool)))
    assert float(none["chunk_episodes"]) == 0 and np.isnan(float(none["chunk_return"]))
