"""The gradient step of the deep agents: the optimiser, the TD loss and the update.

The targets (:func:`~robust_options.qlearning.targets.td_targets`) are computed first, outside
the differentiated function: no gradient flows into them, and autodiff never traces the
(robust) target computation.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import optax

from robust_options.qlearning import targets
from robust_options.qlearning.agent import Agent
from robust_options.qlearning.config import DQNConfig, Hyperparams
from robust_options.qlearning.layout import task_slice
from robust_options.qlearning.network import keep_heads
from robust_options.qlearning.replay import Transition


def learning_rate(config: DQNConfig, rate: float | jax.Array) -> float | jax.Array | optax.Schedule:
    """The constant ``rate``, or (``anneal_lr``) a linear decay to 0 at the run's last update.

    ``rate`` may be traced; the decay's length is set by static fields only: the scan
    steps from the first that learns to the last, times the updates each makes (every
    scan step updates once ``train_every <= num_envs``).
    """
    if not config.anneal_lr:
        return rate
    n = config.num_envs
    first = -(-config.learning_starts // n)  # the first scan step that learns (a ceiling)
    due = (config.max_steps // n - first + 1) * n // max(config.train_every, n)
    return optax.linear_schedule(rate, 0.0, max(1, due * config.updates_per_step))


def make_optimizer(config: DQNConfig, hp: Hyperparams) -> optax.GradientTransformation:
    """Global-norm clipping, then Adam, at (traced) hyperparameters ``hp``.

    Built inside the traced function, so its constants may be tracers; the state's
    structure does not depend on ``hp``. The rate anneals as :func:`learning_rate`.
    """
    return optax.chain(
        optax.clip_by_global_norm(hp.max_grad_norm),
        optax.adam(learning_rate(config, hp.learning_rate), eps=hp.adam_eps),
    )


def loss_inputs(agent: Agent, task: int, batch: Transition, drawn: jax.Array | None) -> jax.Array:
    """The network inputs of the replayed states (with ``omega`` of the drawn models, or
    of the model a privileged agent acted in)."""
    obs = agent.observe(task, batch.state, agent.nominal(task))
    if not agent.config.switches.model_input:
        return obs
    if agent.config.switches.privileged:
        return jnp.concatenate([obs, batch.omega], axis=-1)
    chosen = targets.drawn_params(agent, task, drawn)
    return jnp.concatenate([obs, agent.omega(task, chosen)], axis=-1)


def loss(
    agent: Agent,
    params: Any,
    inputs: Sequence[jax.Array],
    actions: jax.Array,
    target: jax.Array,
    hp: Hyperparams,
    training: jax.Array | None = None,
) -> jax.Array:
    """Sum over tasks (those ``training``, one bool per task, if given) of each head's
    mean Huber TD loss (one trunk pass for all)."""
    tasks = range(agent.num_tasks)
    q = agent.q_grouped(params, tasks, inputs)
    losses = [targets.huber_td_loss(q[k], actions[k], target[k], hp.huber_delta) for k in tasks]
    if training is None:
        return sum(losses)
    return sum(jnp.where(training[k], loss, 0.0) for k, loss in enumerate(losses))


def update(
    agent: Agent,
    params: Any,
    target_params: Any,
    opt_state: Any,
    batch: Transition,
    hp: Hyperparams,
    key: jax.Array | None = None,
    training: jax.Array | None = None,
) -> tuple[Any, Any, jax.Array]:
    """One gradient step: ``(params, opt_state, loss)``; ``key`` draws the per-model
    target's models (unused otherwise).

    ``training`` (one bool per task; default all) restricts the step to those tasks'
    losses, and leaves the heads no training task uses (their weights and Adam moments)
    exactly as they were: the alternating schedule trains the acting head.
    """
    tasks = range(agent.num_tasks)
    batches = [task_slice(batch, k) for k in tasks]
    drawn = [None] * agent.num_tasks
    if agent.config.switches.target == "per-model":
        if key is None:
            raise ValueError("the per-model target draws models: update needs a key")
        drawn = [
            targets.drawn_models(agent, k, key, b.action.shape[0]) for k, b in enumerate(batches)
        ]
    target = jnp.stack(targets.td_targets(agent, target_params, tasks, batches, hp, params, drawn))
    inputs = [loss_inputs(agent, k, b, m) for k, b, m in zip(tasks, batches, drawn, strict=True)]
    value, grads = jax.value_and_grad(
        lambda p: loss(agent, p, inputs, batch.action, target, hp, training)
    )(params)
    updates, new_opt_state = make_optimizer(agent.config, hp).update(grads, opt_state, params)
    new_params = optax.apply_updates(params, updates)
    if training is None:
        return new_params, new_opt_state, value
    heads = jnp.array([agent.head(k) for k in tasks])
    used = jnp.zeros((agent.network.num_heads,), bool).at[heads].max(training)
    return (
        keep_heads(new_params, params, ~used),
        keep_heads(new_opt_state, opt_state, ~used),
        value,
    )
