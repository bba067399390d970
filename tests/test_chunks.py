"""``chunk_steps`` means one thing in every family: env steps per task between checkpoints,
the last chunk maybe shorter, its steps past ``max_steps`` masked."""

import chex
import jax
import numpy as np

from robust_options import algorithms

AC = {"tasks": ("CartPole",), "num_envs": 4, "num_steps": 16, "num_minibatches": 2,
      "num_epochs": 1, "hidden_size": 8, "return_window": 4}  # fmt: skip
ITERATION = 4 * 16  # env steps per iteration


def test_the_actor_critics_last_chunk_runs_only_the_iterations_left():
    """Three iterations in chunks of two (the last of one) end where chunks of one do."""
    runs = {}
    for chunk in (2, 1):
        config = {**AC, "max_steps": 3 * ITERATION, "chunk_steps": chunk * ITERATION}
        algorithm = algorithms.make_train("ppo", config)
        runs[chunk] = (algorithm, *jax.jit(algorithm.train)(jax.random.key(1)))
    (paired, state, metrics), (_, alone, single) = runs[2], runs[1]
    assert paired.num_chunks == 2 and paired.config.notes() == (
        "3 iterations of 64 env steps per task (192 of max_steps 192), in 2 chunks of 2, "
        "the last of 1",
    )
    assert metrics["env_steps"][:, 0].tolist() == [2 * ITERATION, 3 * ITERATION]
    assert metrics["done"].tolist() == [False, True]
    chex.assert_trees_all_close(state, alone, rtol=1e-6, atol=1e-7)
    # The last chunk's means are its one iteration's, not diluted by the masked one.
    for name in ("loss", "entropy", "value"):
        np.testing.assert_allclose(metrics[name][1], single[name][2], rtol=1e-5, err_msg=name)
