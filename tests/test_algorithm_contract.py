"""The one contract: a family defined only here (a random-action learner, registered by the
test) trains, resumes, sweeps, is audited and is searched through ``make_train``, with no
edit anywhere else; no per-family branch in the scripts, the runner, the audit or the search."""

from __future__ import annotations

import csv
import dataclasses
import pathlib
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import KillAfter
from flax import struct

import eval_sweep
import hparam_search
import train
from robust_options import algorithms, envs
from robust_options import config as cfg
from robust_options.algorithm import Algorithm, Family, default_configure, memoryless
from robust_options.envs import sets

ALGO = "coin-flip"


@dataclasses.dataclass(frozen=True)
class CoinConfig:
    """A learner that learns nothing: each action is 1 with probability ``bias``."""

    algo: str = cfg.field(ALGO, "the agent")
    tasks: tuple[str, ...] = cfg.field(("CartPole",), "tasks acted in")
    num_envs: int = cfg.field(4, "environments per task")
    chunk_steps: int = cfg.field(64, "env steps per task in a chunk")
    num_chunks: int = cfg.field(3, "chunks in a run")
    bias: float = cfg.field(0.5, "probability of action 1", traced=True)

    def __post_init__(self) -> None:
        cfg.require(0 <= self.bias <= 1, "bias", self.bias, "in [0, 1]")


@struct.dataclass
class CoinState:
    env_state: envs.EnvState  # (tasks, envs)
    running: jax.Array  # (tasks, envs) return of the episode under way
    finished: jax.Array  # (tasks,) returns of the chunk's finished episodes, summed
    episodes: jax.Array  # (tasks,) since the start
    env_steps: jax.Array  # (tasks,)
    key: jax.Array
    hyperparams: object


def make_train(config: CoinConfig, axis_name: str | None = None) -> Algorithm:
    """The coin-flip learner: a coin per step, in each task's nominal model."""
    del axis_name
    model_sets = {task: sets.paper_set(task) for task in config.tasks}
    task_envs = [envs.make(task) for task in config.tasks]
    nominals = [model_sets[task].nominal for task in config.tasks]
    n, steps = config.num_envs, config.chunk_steps // config.num_envs

    def flip(key, bias):
        return jax.random.bernoulli(key, bias).astype(jnp.int32)

    def init(key, hp):
        keys = jax.random.split(key, len(task_envs) + 1)
        reset = [
            jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k, n), p)[1]
            for env, p, k in zip(task_envs, nominals, keys[1:], strict=True)
        ]
        zeros = jnp.zeros((len(task_envs),), jnp.int32)
        return CoinState(
            env_state=jax.tree.map(lambda *x: jnp.stack(x), *reset),
            running=jnp.zeros((len(task_envs), n)),
            finished=jnp.zeros((len(task_envs),)),
            episodes=zeros,
            env_steps=zeros,
            key=jax.random.key_data(keys[0]),
            hyperparams=hp,
        )

    def step(state, _):
        key, *task_keys = jax.random.split(jax.random.wrap_key_data(state.key), len(task_envs) + 1)
        out = []
        for k, (env, p) in enumerate(zip(task_envs, nominals, strict=True)):
            flip_key, step_key = jax.random.split(task_keys[k])
            env_state = jax.tree.map(lambda x, k=k: x[k], state.env_state)
            actions = jax.vmap(flip, in_axes=(0, None))(
                jax.random.split(flip_key, n), state.hyperparams.bias
            )
            step_keys = jax.random.split(step_key, n)
            _, new, reward, done, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                step_keys, env_state, actions, p
            )
            out.append((new, reward, done))
        new, reward, done = (
            jax.tree.map(lambda *x: jnp.stack(x), *part) for part in zip(*out, strict=True)
        )
        ret = state.running + reward
        state = state.replace(
            env_state=new,
            running=jnp.where(done, 0.0, ret),
            finished=state.finished + jnp.sum(jnp.where(done, ret, 0.0), axis=1),
            episodes=state.episodes + jnp.sum(done, axis=1),
            env_steps=state.env_steps + n,
            key=jax.random.key_data(key),
        )
        return state, jnp.sum(done, axis=1)

    def run_chunk(state):
        state = state.replace(finished=jnp.zeros_like(state.finished))
        state, ended = jax.lax.scan(step, state, length=steps)
        count = jnp.sum(ended, axis=0)
        metrics = {
            "env_steps": state.env_steps,
            "episodes": state.episodes,
            "chunk_episodes": count,
            "chunk_return": jnp.where(count > 0, state.finished / jnp.maximum(count, 1), jnp.nan),
            "nonfinite_loss": jnp.zeros((), bool),
            "done": jnp.zeros((), bool),
        }
        return state, metrics

    def policy(state, task):
        del task
        return memoryless(lambda key, obs: flip(key, state.hyperparams.bias))

    return Algorithm(config, model_sets, init, run_chunk, config.num_chunks, policy)


COIN = Family("coin", CoinConfig, (ALGO,), default_configure(CoinConfig), make_train, ("algo",))


@pytest.fixture
def coin_family(monkeypatch):
    """The coin-flip family, registered for one test only."""
    monkeypatch.setitem(algorithms.FAMILIES, COIN.name, COIN)
    return COIN


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_family_of_a_test_file_trains_resumes_sweeps_is_audited_and_searched(
    coin_family, tmp_path, monkeypatch, capsys
):
    flags = ["--algo", ALGO, "--seeds", "2", "--eval-episodes", "4"]
    whole, part = tmp_path / "whole", tmp_path / "part"
    assert train.main([*flags, "--out", str(whole)]) == 0
    with monkeypatch.context() as patch:  # killed while reporting chunk 2 of 3
        patch.setattr(sys, "stdout", KillAfter(1))
        with pytest.raises(KeyboardInterrupt):
            train.main([*flags, "--out", str(part)])
    assert len(read_csv(part / "metrics.csv")) == 2 * 2
    assert train.main(["--out", str(part), "--resume", "--eval-episodes", "4"]) == 0
    assert read_csv(whole / "metrics.csv") == read_csv(part / "metrics.csv")
    _, state_whole, _ = algorithms.restore(whole)
    _, state_part, _ = algorithms.restore(part)
    jax.tree.map(np.testing.assert_array_equal, state_whole, state_part)
    rows = read_csv(whole / "metrics.csv")
    assert [float(r["env_steps/CartPole"]) for r in rows] == [64, 64, 128, 128, 192, 192]

    # Swept over pole lengths: a coin cannot balance a pole, whatever its length.
    sweep_out = tmp_path / "sweep"
    grid = "CartPole:length=0.5:2:2"
    argv = [str(whole), "--grid", grid, "--episodes", "4", "--out", str(sweep_out)]
    assert eval_sweep.main(argv) == 0
    swept = read_csv(sweep_out / "sweep.csv")
    assert {r["algo"] for r in swept} == {ALGO} and len(swept) == 2 * 2
    assert all(0 < float(r["mean_return"]) < 100 for r in swept)

    # Audited over a box: every seed gets a worst model inside it.
    audit_out = tmp_path / "audit"
    argv = [str(whole), "--attack", "CartPole:length=0.5~2", "--budget", "8",
            "--search-episodes", "2", "--validation-episodes", "2", "--final-episodes", "2",
            "--episodes", "4", "--out", str(audit_out)]  # fmt: skip
    assert eval_sweep.main(argv) == 0
    audited = read_csv(audit_out / "audit.csv")
    assert len(audited) == 2 and all(0.5 <= float(r["worst_length"]) <= 2 for r in audited)

    # Searched over its traced field: the coin that always pushes right falls fastest.
    search_out = tmp_path / "search"
    argv = ["--algo", ALGO, "--space", "bias=0,0.5,1", "--method", "grid", "--seeds", "1",
            "--episodes", "4", "--grid", grid, "--out", str(search_out)]  # fmt: skip
    assert hparam_search.main(argv) == 0
    ranked = read_csv(search_out / "results.csv")
    assert {float(r["bias"]) for r in ranked} == {0.0, 0.5, 1.0}
    assert float(ranked[0]["bias"]) == 0.5
    capsys.readouterr()


SCRIPTS = ["train.py", "eval_sweep.py", "hparam_search.py"]
LIBRARY = ["runner.py", "audit", "search", "sweep.py", "evaluate.py"]
# A family's package or config class, in code (imports, names), not in prose.
FAMILY_NAMES = (
    r"robust_options\.(?:qlearning|actor_critic|linear)\b|import (?:qlearning|actor_critic|linear)"
    r"\b|\b(?:DQNConfig|ACConfig|RopiConfig|ActorCriticConfig)\b"
)


def test_no_script_runner_audit_or_search_branches_on_a_family():
    """The drivers see families only through the registry and the contract."""
    root = pathlib.Path(__file__).parents[1]
    src = root / "src" / "robust_options"
    paths = [root / s for s in SCRIPTS]
    for name in LIBRARY:
        path = src / name
        paths += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    for path in paths:
        code = path.read_text()
        found = re.findall(FAMILY_NAMES, code)
        assert not found, f"{path.relative_to(root)} names a family: {sorted(set(found))}"
