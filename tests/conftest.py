"""Shared small configs and builders for the tests (import them: ``from conftest import ...``)."""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import tempfile
from collections.abc import Sequence
from typing import Any

import jax

# One persistent compilation cache per test process and the processes it starts: tests
# build the same small programs anew (a new closure is a new jit; a script's smoke test,
# a new process), and the cache keys a program by its HLO, so a rebuild loads the
# executable compiled first (the same binary, so the same results). Each xdist worker has
# a directory of its own (jax writes its entries without a lock); the process that made
# them removes them all at its exit, unless they are under a directory given in
# ``ROBUST_OPTIONS_TEST_CACHE`` (kept across runs).
CACHE_VARIABLE = "ROBUST_OPTIONS_TEST_CACHE"
if not os.environ.get(CACHE_VARIABLE):
    os.environ[CACHE_VARIABLE] = tempfile.mkdtemp(prefix="robust-options-test-cache-")
    atexit.register(shutil.rmtree, os.environ[CACHE_VARIABLE], ignore_errors=True)
_CACHE = os.path.join(os.environ[CACHE_VARIABLE], os.environ.get("PYTEST_XDIST_WORKER", "main"))
# Every program, however fast it compiled: a test's programs are small, and many of them.
os.environ.update(JAX_COMPILATION_CACHE_DIR=_CACHE, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
jax.config.update("jax_compilation_cache_dir", _CACHE)  # jax read the variables on import
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

# Tests compile hundreds of small programs and run each briefly, so XLA's optimisation
# passes cost more than they save: the suite, and every script it starts, compiles with
# ``jax_disable_most_optimizations`` (a third less time). Only float rounding may change;
# the golden runs, recorded optimised, compile optimised (test_golden_runs.py), as does
# everything with ``ROBUST_OPTIONS_TEST_OPTIMIZE=1``.
OPTIMIZE_VARIABLE = "ROBUST_OPTIONS_TEST_OPTIMIZE"
if os.environ.get(OPTIMIZE_VARIABLE) != "1":
    os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1"
    jax.config.update("jax_disable_most_optimizations", True)

# The tests marked ``two_devices`` (the work queue split over devices) need two CPU devices,
# which would slow the rest: one of two CPU devices runs a single-device program slower
# than a lone device does (BENCHMARKS.md, "Audit"). test_two_devices.py runs
# them in a child process with this variable set; set before jax's first computation, which
# importing robust_options makes (its params constants).
TWO_DEVICES_VARIABLE = "ROBUST_OPTIONS_TEST_TWO_DEVICES"
if os.environ.get(TWO_DEVICES_VARIABLE) == "1":
    jax.config.update("jax_num_cpu_devices", 2)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from robust_options import envs, qlearning  # noqa: E402
from robust_options.envs.sets import UncertaintySet  # noqa: E402

# The modules whose tests each take minutes (a child pytest, a reproduction's subprocesses):
# run first, so that the other workers take the rest of the suite meanwhile, instead of
# one of them running last, alone, after the others are done.
FIRST = ("test_two_devices.py", "test_reproduce.py")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Moves the tests of :data:`FIRST` to the front (each module's order kept); skips the
    ``two_devices`` tests where jax has one device (test_two_devices.py runs them)."""
    rank = {name: i for i, name in enumerate(FIRST)}
    first = lambda item: rank.get(item.path.name, len(FIRST))
    items[:] = sorted(items, key=first)  # stable: the order within each group is kept
    if jax.device_count() >= 2:
        return
    skip = pytest.mark.skip(reason="needs 2 devices: run by test_two_devices.py in a child process")
    for item in items:
        if "two_devices" in item.keywords:
            item.add_marker(skip)


# A CartPole-only deep config small enough to compile and run in a second or two.
SMALL_DEEP: dict[str, Any] = dict(
    tasks=("CartPole",),
    total_episodes=None,
    max_steps=100,
    chunk_steps=50,
    buffer_size=128,
    batch_size=8,
    learning_starts=20,
    target_update_every=10,
    exploration_steps=100,
    hidden_size=32,
)

GAMMA = 0.9  # far from 1, so a dropped or spurious bootstrap changes the target a lot


def small_deep(**changes: Any) -> qlearning.DQNConfig:
    """:data:`SMALL_DEEP` with ``changes``."""
    return qlearning.DQNConfig(**{**SMALL_DEEP, **changes})


def agent_of(
    config: qlearning.DQNConfig, sets: Sequence[UncertaintySet] | None = None
) -> qlearning.DQN:
    """The agent of ``config`` against ``sets`` (default: the config's own, algorithm once)."""
    return qlearning.make_dqn(config, config.uncertainty_sets() if sets is None else sets)


def small_two_models(**changes: Any) -> qlearning.DQNConfig:
    """A smaller CartPole-only config with two models per set (``gamma`` :data:`GAMMA`)."""
    base = dict(
        target_update_every=1,
        max_steps=80,
        chunk_steps=40,
        buffer_size=256,
        batch_size=8,
        learning_starts=20,
        exploration_steps=100,
        hidden_size=16,
        gamma=GAMMA,
        num_models=2,
    )
    return small_deep(**{**base, **changes})


@functools.cache
def two_task_trainer(algo: str, **changes: Any) -> qlearning.DQN:
    """The agent of ``algo`` on both tasks (the defaults otherwise, ``gamma`` :data:`GAMMA`)."""
    return agent_of(qlearning.DQNConfig(algo=algo, gamma=GAMMA, **changes))


def scaled_params(trainer: qlearning.DQN, seed: int) -> Any:
    """Initial parameters of ``seed`` times 3: Q-values of varied sign, distinct argmaxes."""
    params = jax.jit(trainer.init)(jax.random.key(seed)).params
    return jax.tree.map(lambda w: 3.0 * w, params)


def random_states(env: Any, key: jax.Array, n: int) -> jax.Array:
    """``n`` physical states of ``env`` far from the reset distribution."""
    if env.name == "CartPole":  # near the thresholds, so some steps terminate
        low, high = jnp.array([-2.6, -2.0, -0.24, -2.0]), jnp.array([2.6, 2.0, 0.24, 2.0])
    else:  # every angle, so some steps reach the goal height
        low, high = jnp.array([-np.pi, -np.pi, -3.0, -3.0]), jnp.array([np.pi, np.pi, 3.0, 3.0])
    return jax.random.uniform(key, (n, 4), minval=low, maxval=high)


def transitions_from(env: Any, nominal: Any, s: jax.Array, key: jax.Array) -> qlearning.Transition:
    """The nominal model's transitions from states ``s`` under random actions."""
    a = jax.random.randint(key, s.shape[:1], 0, env.num_actions(nominal))
    step = jax.vmap(lambda s, a: env.step_env(envs.EnvState(s, jnp.int32(0)), a, nominal))
    _, next_state, reward, terminated, _ = step(s, a)
    return qlearning.Transition(s, a, reward, terminated, next_state.physics)


def random_transitions(env: Any, nominal: Any, key: jax.Array, n: int) -> qlearning.Transition:
    """``n`` transitions of the nominal model from :func:`random_states`."""
    return transitions_from(env, nominal, random_states(env, key, n), jax.random.fold_in(key, 1))


def random_batch(trainer: qlearning.DQN, key: jax.Array, n: int) -> qlearning.Transition:
    """``n`` CartPole transitions from wide random states under random actions."""
    env, nominal = trainer.agent.envs[0], trainer.agent.nominal(0)
    s = jax.random.uniform(key, (n, 4), minval=-2.0, maxval=2.0) * jnp.array([1, 1, 0.1, 1])
    a = jax.random.randint(jax.random.fold_in(key, 1), (n,), 0, 2)
    step = jax.vmap(lambda s, a: env.step_env(envs.EnvState(s, jnp.int32(0)), a, nominal))
    _, next_state, reward, terminated, _ = step(s, a)
    return qlearning.Transition(s, a, reward, terminated, next_state.physics)


def head_params(params: dict, head: int) -> dict:
    """Head ``head``'s slice of a :class:`~robust_options.qlearning.QNetwork`'s ``params``."""
    return jax.tree.map(lambda x: x[head], params["heads"])


class KillAfter:
    """A log stream (or stdout) that raises after ``n`` progress lines, like a kill mid-run."""

    def __init__(self, n):
        self.lines, self.n = 0, n

    def write(self, text):
        if text.startswith("[chunk"):
            self.lines += 1
            if self.lines > self.n:
                raise KeyboardInterrupt
        return len(text)

    def flush(self):
        pass
