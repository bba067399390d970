"""Acting for the actor-critic: each task's environments, the models they act in, returns.

Every environment holds the params of the model it acts in (:attr:`TaskState.params`),
drawn at each reset by the algorithm's nature: the nominal model; a uniform draw from the
set, or from the box a set of held points stands for (domain randomisation, EPOpt); or,
with probability ``worst_model_rate``, the held model of lowest recent return (the
episode-static adversary of the deep family's ``dr-worst``,
:func:`robust_options.qlearning.acting.worst_model`). A reset after an episode starts in the
newly drawn model.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from robust_options.actor_critic.config import ACConfig, Hyperparams
from robust_options.envs.boxes import box_of
from robust_options.envs.environment import EnvState
from robust_options.envs.sets import UncertaintySet
from robust_options.qlearning.acting import record_returns, worst_model

NORMALIZED_CLIP = 10.0  # normalised inputs are clipped to +- this


@struct.dataclass
class Normalizer:
    """Running mean and variance of the (padded) observations (Chan et al.'s parallel
    update), saved with the run so that a resumed run and a sweep see its statistics."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array

    @classmethod
    def empty(cls, size: int) -> Normalizer:
        return cls(jnp.zeros((size,)), jnp.ones((size,)), jnp.float32(1e-4))

    def apply(self, obs: jax.Array) -> jax.Array:
        z = (obs - self.mean) / jnp.sqrt(self.var + 1e-8)
        return jnp.clip(z, -NORMALIZED_CLIP, NORMALIZED_CLIP)

    def update(self, obs: jax.Array) -> Normalizer:
        """The statistics with ``obs`` (``(..., size)``) added."""
        x = obs.reshape(-1, obs.shape[-1])
        n, mean, var = x.shape[0], jnp.mean(x, 0), jnp.var(x, 0)
        total = self.count + n
        delta = mean - self.mean
        new_mean = self.mean + delta * n / total
        m2 = self.var * self.count + var * n + delta**2 * self.count * n / total
        return Normalizer(new_mean, m2 / total, total)


@struct.dataclass
class TaskState:
    """One task's ``num_envs`` environments and its episode statistics."""

    env_state: EnvState
    obs: jax.Array  # (N, obs_size), raw
    params: Any  # (N, ...): the model each environment acts in
    model: jax.Array  # (N,) its index in the set, -1 for a draw from the box or nominal
    running_return: jax.Array  # (N,)
    recent_returns: jax.Array  # (return_window,), a ring of finished episodes' returns
    episodes: jax.Array  # () finished episodes
    model_return: jax.Array  # (K,) recent mean return per held model (the worst nature)
    model_episodes: jax.Array  # (K,)
    normalizer: Normalizer


def _pick(tree: Any, i: jax.Array) -> Any:
    return jax.tree.map(lambda x: x[i], tree)


def draw(
    config: ACConfig, model_set: UncertaintySet, ts_models: tuple[jax.Array, jax.Array],
    key: jax.Array, n: int, hp: Hyperparams,
) -> tuple[Any, jax.Array]:  # fmt: skip
    """``n`` models for environments that reset: ``(params (n, ...), index (n,))``."""
    nature = config.switches.nature
    k = model_set.num_models
    if nature == "nominal":
        params = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))), model_set.nominal)
        return params, jnp.full((n,), -1, jnp.int32)
    index_key, unit_key, worst_key, coin_key = jax.random.split(key, 4)
    made = box_of(model_set)
    if made is None:
        index = jax.random.randint(index_key, (n,), 0, k)
        params = _pick(model_set.params, index)
    else:
        index = jnp.full((n,), -1, jnp.int32)
        params = made.at_unit(jax.random.uniform(unit_key, (n, made.dims)))
    if nature == "worst":
        worst = worst_model(*ts_models, worst_key)
        coin = jax.random.bernoulli(coin_key, hp.worst_model_rate, (n,))
        index = jnp.where(coin, worst, index)
        worst_params = _pick(model_set.params, jnp.full((n,), worst))
        params = jax.tree.map(lambda w, p: jnp.where(_rows(coin, p), w, p), worst_params, params)
    return params, index


def _rows(mask: jax.Array, x: jax.Array) -> jax.Array:
    return mask.reshape(mask.shape + (1,) * (x.ndim - 1))


def init_task(
    config: ACConfig, env: Any, model_set: UncertaintySet, input_size: int, key: jax.Array,
    hp: Hyperparams,
) -> TaskState:  # fmt: skip
    """Every environment of a task reset in a model of its nature; ``input_size``: the
    padded observation's, which the normaliser tracks."""
    n, k = config.num_envs, model_set.num_models
    model_key, reset_key = jax.random.split(key)
    models = (jnp.zeros((k,)), jnp.zeros((k,), jnp.int32))
    params, index = draw(config, model_set, models, model_key, n, hp)
    obs, env_state = jax.vmap(env.reset)(jax.random.split(reset_key, n), params)
    return TaskState(
        env_state=env_state,
        obs=obs,
        params=params,
        model=index,
        running_return=jnp.zeros((n,)),
        recent_returns=jnp.zeros((config.return_window,)),
        episodes=jnp.int32(0),
        model_return=models[0],
        model_episodes=models[1],
        normalizer=Normalizer.empty(input_size),
    )


def step(
    config: ACConfig, env: Any, model_set: UncertaintySet, ts: TaskState, action: jax.Array,
    key: jax.Array, hp: Hyperparams,
) -> tuple[TaskState, tuple[jax.Array, ...]]:  # fmt: skip
    """One step of every environment; finished ones reset in a freshly drawn model.

    Returns the new state and ``(next_obs, reward, terminated, done)``, ``next_obs`` the
    observation reached before any reset (the bootstrap of a truncated episode).
    """
    n = config.num_envs
    next_obs, env_state, reward, terminated, truncated = jax.vmap(env.step_env)(
        ts.env_state, action, ts.params
    )
    done = terminated | truncated
    draw_key, reset_key = jax.random.split(key)
    ret = ts.running_return + reward
    counted = done & (ts.model >= 0)
    model_return, model_episodes = record_returns(
        ts.model_return[None], ts.model_episodes[None], jnp.maximum(ts.model, 0)[None],
        ret[None], counted[None], config.return_window,
    )  # fmt: skip
    new_params, new_index = draw(
        config, model_set, (model_return[0], model_episodes[0]), draw_key, n, hp
    )
    reset_obs, reset_state = jax.vmap(env.reset)(jax.random.split(reset_key, n), new_params)
    where = lambda new, old: jax.tree.map(lambda a, b: jnp.where(_rows(done, a), a, b), new, old)
    slots = (ts.episodes + jnp.cumsum(done) - 1) % config.return_window
    recent = ts.recent_returns.at[jnp.where(done, slots, config.return_window)].set(
        ret, mode="drop"
    )
    ts = ts.replace(
        env_state=where(reset_state, env_state),
        obs=where(reset_obs, next_obs),
        params=where(new_params, ts.params),
        model=jnp.where(done, new_index, ts.model),
        running_return=jnp.where(done, 0.0, ret),
        recent_returns=recent,
        episodes=ts.episodes + jnp.sum(done).astype(jnp.int32),
        model_return=model_return[0],
        model_episodes=model_episodes[0],
    )
    return ts, (next_obs, reward, terminated, done)


def recent_mean(ts: TaskState) -> jax.Array:
    """Mean return of the last ``return_window`` finished episodes (NaN before the first)."""
    window = ts.recent_returns.shape[0]
    filled = jnp.minimum(ts.episodes, window)
    kept = jnp.arange(window) < filled
    return jnp.where(filled > 0, jnp.sum(jnp.where(kept, ts.recent_returns, 0.0)) / filled, jnp.nan)
