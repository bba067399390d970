"""One meaning per metric name in every family: each family's ``run_chunk`` reports only
names declared in ``trainer.METRICS``, with per-task metrics a vector over the tasks, and
the linear agents count their chunk's episodes as ``chunk_*``, not as the deep agents'
cumulative ``episodes``. Shapes only (``jax.eval_shape``): nothing compiles."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SMALL_DEEP

from robust_options import algorithms
from robust_options.linear.rollout import Transition, episode_metrics
from robust_options.trainer import METRICS, REQUIRED_METRICS

# One algorithm per family, in tiny configs (only traced).
FAMILIES = {
    "deep": ("odqn", {**SMALL_DEEP, "tasks": ("CartPole", "Acrobot")}),
    "linear": ("asap", {"chunk_steps": 10, "num_chunks": 1}),
    "ropi": ("ropi", {"num_envs": 2, "rollout_steps": 5, "chunk_iterations": 1, "num_chunks": 1}),
}
PER_TASK = {"deep": {"env_steps", "episodes", "episode_return"}, "linear": set(), "ropi": set()}


def chunk_metric_shapes(algo, overrides):
    """The shapes of one seed's chunk metrics, and its tasks."""
    trainer = algorithms.ALGO_FAMILY[algo].build(algo, overrides).trainer
    state = jax.eval_shape(trainer.init, jax.random.key(0))
    _, metrics = jax.eval_shape(trainer.run_chunk, state)
    return {name: m.shape for name, m in metrics.items()}, trainer.tasks


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_reports_declared_metrics_per_task_where_per_task(family):
    shapes, tasks = chunk_metric_shapes(*FAMILIES[family])
    assert set(REQUIRED_METRICS) <= set(shapes) <= set(METRICS), set(shapes) - set(METRICS)
    per_task = {name for name, shape in shapes.items() if shape != ()}
    assert per_task == PER_TASK[family]
    assert all(shapes[name] == (len(tasks),) for name in per_task)
    # A chunk's count is a chunk_* name: the deep agents' episodes count since the start.
    assert ("episodes" in shapes) == (family == "deep") != ("chunk_episodes" in shapes)


def test_the_linear_chunk_metrics_count_the_chunks_episodes_only():
    done = jnp.array([True, False, True, False, False])
    returns = jnp.array([5.0, 99.0, 7.0, 99.0, 99.0])  # 99: an episode still running
    zeros = jnp.zeros(5)
    batch = Transition(zeros, zeros, zeros, zeros, zeros, zeros, done, returns)
    got = episode_metrics(batch)
    assert float(got["chunk_episodes"]) == 2 and float(got["chunk_return"]) == 6.0
    none = episode_metrics(batch.replace(done=jnp.zeros(5, bool)))
    assert float(none["chunk_episodes"]) == 0 and np.isnan(float(none["chunk_return"]))
