"""The TD targets of the deep agents: free functions of an agent, its params and a batch.

For a replayed transition ``(s, a, r, terminated, s')`` of task ``k`` the target backs up
``r_p + gamma (1 - terminated_p) V(s'_p)``, ``s'_p = transition(s, a, p)``, in:

* the stored outcome only (``"nominal"``: DQN, Option-DQN, domain randomisation);
* every model of the set, reduced by :data:`robust_options.robust.REDUCTIONS` (``"min"``:
  RO-DQN, the paper's section "Non-linear ROPI: RO-DQN", after Shashua and Mannor 2017;
  ``"mean"``: soft-robust, Derman et al. 2018; ``"cvar"``; ``"contamination"``), or the
  model another estimate finds worst (``"double"``);
* one model drawn from the set per transition, with no reduction (``"per-model"``): the
  episode-static agent learns ``Q(s, a, omega)`` toward
  ``r_w + gamma (1 - d_w) max_a' Q_target(s'_w, a', omega_w)``.

Each model's own reward and termination are used (or the observed ones). Targets bootstrap
through truncation (a time limit), never through termination. ``V(s') = max_a' Q_target``,
or with double DQN (van Hasselt et al. 2016) ``Q_target(s', argmax_a' Q_online(s', a'))``.
A task's set may be a box, held as its points (:func:`~robust_options.envs.boxes.held_points`):
the ``"min"`` target then searches it by projected gradient through the dynamics, and the
per-model target draws ``omega`` uniformly from it. One target-network pass (and one
online pass where the target needs it) serves every task and model (``QNetwork.grouped``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from robust_options import envs, robust
from robust_options.envs.boxes import Box, box_of
from robust_options.qlearning.agent import Agent
from robust_options.qlearning.config import Hyperparams
from robust_options.qlearning.replay import Transition

Outcome = tuple[jax.Array, jax.Array, jax.Array]  # network inputs of s', reward, terminated


def td_targets(
    agent: Agent,
    target_params: Any,
    tasks: Sequence[int],
    batches: Sequence[Transition],
    hp: Hyperparams,
    online_params: Any,
    drawn: Sequence[jax.Array | None] | None = None,
) -> list[jax.Array]:
    """The TD target of every transition of each task's batch.

    ``drawn``: per task, the models :func:`drawn_models` drew (per-model target only).
    """
    c = agent.config
    drawn = [None] * len(tasks) if drawn is None else drawn
    if c.switches.target == "min" and any(task_box(agent, k) is not None for k in tasks):
        return _box_min_split(agent, target_params, tasks, batches, hp, online_params)
    outcomes = [
        next_outcomes(agent, k, b, m) for k, b, m in zip(tasks, batches, drawn, strict=True)
    ]
    if c.switches.target == "double":  # one online pass over every model
        q_all = agent.q_grouped(online_params, tasks, [o for o, _, _ in outcomes])
        chosen = [worst_by(o, q, hp.gamma) for o, q in zip(outcomes, q_all, strict=True)]
        outcomes, q_online = [x[:3] for x in chosen], [x[3] for x in chosen]
    elif c.double_dqn:
        q_online = agent.q_grouped(online_params, tasks, [o for o, _, _ in outcomes])
    else:
        q_online = [None] * len(outcomes)
    q_target = agent.q_grouped(target_params, tasks, [o for o, _, _ in outcomes])
    out = []
    for k, (_, r, d), qt, qo in zip(tasks, outcomes, q_target, q_online, strict=True):
        y = robust.backup(r, d, greedy_value(qt, qo if c.double_dqn else None), hp.gamma)
        out.append(bound(agent, k, reduce(agent, y, hp), hp))
    return out


def td_target(
    agent: Agent,
    target_params: Any,
    task: int,
    batch: Transition,
    hp: Hyperparams,
    online_params: Any,
    drawn: jax.Array | None = None,
) -> jax.Array:
    """:func:`td_targets` of one task's batch."""
    return td_targets(agent, target_params, [task], [batch], hp, online_params, [drawn])[0]


def next_outcomes(agent: Agent, task: int, batch: Transition, drawn: jax.Array | None) -> Outcome:
    """What ``task``'s batch bootstraps from: ``(B, ...)`` for the nominal and per-model
    targets, ``(B, K, ...)`` over the set (``K + 1``, the stored outcome last, for
    ``"contamination"``: the nominal backup :data:`robust.REDUCTIONS` takes last)."""
    kind, c = agent.config.switches.target, agent.config
    if kind == "nominal":
        obs = agent.observe(task, batch.next_state, agent.nominal(task))
        if c.switches.privileged:  # at the omega it acted in (a ToldTransition's)
            obs = jnp.concatenate([obs, batch.omega], axis=-1)
        return obs, batch.reward, batch.terminated
    env, models = agent.envs[task], agent.uncertainty[task].params
    observed = (batch.reward, batch.terminated) if c.nominal_reward_termination else None
    if kind == "per-model":
        chosen = drawn_params(agent, task, drawn)  # one model per transition
        s_next, reward, terminated = drawn_outcomes(env, batch, chosen, observed)
        obs = jax.vmap(lambda s, p: agent.observe(task, s, p))(s_next, chosen)
        return jnp.concatenate([obs, agent.omega(task, chosen)], -1), reward, terminated
    s_next, reward, terminated = set_outcomes(env, batch, models, observed)
    observe = lambda s, p: agent.observe(task, s, p)
    obs = jax.vmap(observe, in_axes=(1, 0), out_axes=1)(s_next, models)
    if kind == "contamination":  # the stored outcome, last
        stored = agent.observe(task, batch.next_state, agent.nominal(task))
        last = lambda x, y: jnp.concatenate([x, y[:, None]], axis=1)
        obs, reward = last(obs, stored), last(reward, batch.reward)
        terminated = last(terminated, batch.terminated)
    return obs, reward, terminated


def reduce(agent: Agent, y: jax.Array, hp: Hyperparams) -> jax.Array:
    """The target from the per-model backups ``y`` (last axis models): reduced by the
    config's target (:func:`robust_options.robust.reduce_models`), else ``y`` itself (the
    nominal, per-model and double targets have one backup per transition already)."""
    kind = agent.config.switches.target
    if kind not in robust.REDUCTIONS:
        return y
    strength = {"cvar": hp.cvar_alpha, "contamination": hp.contamination}.get(kind)
    return robust.reduce_models(y, kind, strength)


def bound(agent: Agent, task: int, y: jax.Array, hp: Hyperparams) -> jax.Array:
    """``y``, clipped to ``task``'s possible returns when ``bounded_targets`` is on."""
    if not agent.config.bounded_targets:
        return y
    return bounded(y, envs.TASKS[agent.envs[task].name].reward_per_step, hp.gamma)


# ---- the models a target draws, and boxes ------------------------------------------------
def task_box(agent: Agent, task: int) -> Box | None:
    """``task``'s box if its set holds a box's points."""
    return box_of(agent.uncertainty[task])


def drawn_models(agent: Agent, task: int, key: jax.Array, n: int) -> jax.Array:
    """``n`` models drawn uniformly from ``task``'s set (the per-model target): indices
    into a finite set; in a box, unit coordinates ``(n, d)`` (uniform in the box)."""
    key = jax.random.fold_in(key, task)
    made = task_box(agent, task)
    if made is not None:
        return jax.random.uniform(key, (n, made.dims))
    return jax.random.randint(key, (n,), 0, len(agent.uncertainty[task]))


def drawn_params(agent: Agent, task: int, drawn: jax.Array) -> Any:
    """The params of the models :func:`drawn_models` drew (leading axis: draws)."""
    made = task_box(agent, task)
    if made is not None:
        return made.at_unit(drawn)
    return jax.tree.map(lambda x: x[drawn], agent.uncertainty[task].params)


def _box_min_split(
    agent: Agent,
    target_params: Any,
    tasks: Sequence[int],
    batches: Sequence[Transition],
    hp: Hyperparams,
    online_params: Any,
) -> list[jax.Array]:
    """:func:`td_targets` of the robust min when some tasks' sets are boxes: theirs by
    :func:`box_min_target`, the others' as over any finite set."""
    finite = [i for i, k in enumerate(tasks) if task_box(agent, k) is None]
    out = {}
    if finite:
        rest = [tasks[i] for i in finite], [batches[i] for i in finite]
        ys = td_targets(agent, target_params, *rest, hp, online_params)
        out = dict(zip(finite, ys, strict=True))
    for i, (k, b) in enumerate(zip(tasks, batches, strict=True)):
        if i not in out:
            y = box_min_target(agent, target_params, k, b, hp, online_params)
            out[i] = bound(agent, k, y, hp)
    return [out[i] for i in range(len(tasks))]


def box_min_target(
    agent: Agent,
    target_params: Any,
    task: int,
    batch: Transition,
    hp: Hyperparams,
    online_params: Any,
) -> jax.Array:
    """The robust min over ``task``'s box of each transition of its batch, ``(B,)``
    (:func:`box_min_targets`), with ``V(s') = max_a' Q_target(s', a')`` (or double
    DQN's), searched from the points the agent holds of the box (so never above their
    min)."""
    c, made = agent.config, task_box(agent, task)

    def next_value(s_next: jax.Array, params: Any) -> jax.Array:
        obs = agent.observe(task, s_next, params)
        online = agent.q_values(online_params, task, obs) if c.double_dqn else None
        return greedy_value(agent.q_values(target_params, task, obs), online)

    held = agent.uncertainty[task].values
    starts = made.to_unit(np.stack([held[n] for n in made.fields], axis=-1))
    observed = (batch.reward, batch.terminated) if c.nominal_reward_termination else None
    return box_min_targets(
        agent.envs[task], batch, made, next_value, hp.gamma, starts, c.box_steps, observed
    )


# ---- array-level pieces ------------------------------------------------------------------
def greedy_value(q_target: jax.Array, q_online: jax.Array | None = None) -> jax.Array:
    """``max_a' Q_target(s', a')``, or the double estimator when ``q_online`` is given.

    With double DQN the online network picks the action and the target network values
    it, so one network's overestimated action is not also the value bootstrapped from.
    """
    if q_online is None:
        return jnp.max(q_target, axis=-1)
    greedy = jnp.argmax(q_online, axis=-1)
    return jnp.take_along_axis(q_target, greedy[..., None], axis=-1)[..., 0]


def set_outcomes(
    env: Any, batch: Transition, models: Any, observed: tuple | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(s'_p, r_p, terminated_p)`` of every stored ``(s, a)`` in every model, ``(B, K, ...)``."""
    outcomes = jax.vmap(robust.model_outcomes, in_axes=(None, 0, 0, None, 0))
    return outcomes(env, batch.state, batch.action, models, observed)


def drawn_outcomes(
    env: Any, batch: Transition, chosen: Any, observed: tuple | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(s'_w, r_w, terminated_w)`` of each stored ``(s, a)`` in its own model ``chosen[b]``
    (params with a leading batch axis), ``(B, ...)``."""
    one = jax.tree.map(lambda x: x[:, None], chosen)  # a set of one model per transition
    outcome = jax.vmap(robust.model_outcomes, in_axes=(None, 0, 0, 0, 0))
    s_next, reward, terminated = outcome(env, batch.state, batch.action, one, observed)
    return s_next[:, 0], reward[:, 0], terminated[:, 0]


def box_min_targets(
    env: Any,
    batch: Transition,
    box: Box,
    next_value: Callable[[jax.Array, Any], jax.Array],
    gamma: jax.Array,
    starts: jax.Array,
    steps: int,
    observed: tuple | None = None,
) -> jax.Array:
    """The robust target over a box of models of every stored ``(s, a)``, ``(B,)``:
    ``min_{p in box} r_p + gamma (1 - terminated_p) V(s'_p)`` by
    :func:`robust_options.robust.box_inner_min` from ``starts`` (unit coordinates).

    ``observed``: the batch's ``(reward, terminated)``, for the nominal reward and
    termination in every model.
    """

    def one(s: jax.Array, a: jax.Array, seen: tuple | None) -> jax.Array:
        return robust.box_inner_min(env, s, a, box, next_value, gamma, starts, steps, seen)[0]

    return jax.vmap(one)(batch.state, batch.action, observed)


def worst_by(
    outcome: tuple[jax.Array, jax.Array, jax.Array], q: jax.Array, gamma: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The double estimator's choice: per transition, the outcome ``(obs, r, terminated)``
    (leaves ``(B, K, ...)``) of the model whose backup under ``q`` (the online network's
    Q-values there) is lowest, and ``q`` at it; leaves ``(B, ...)``.

    The target network then values only the chosen outcomes (one row per transition), so
    the double estimator costs one online pass over every model, not two target passes.
    """
    obs, reward, terminated = outcome
    by_q = robust.backup(reward, terminated, greedy_value(q), gamma)
    worst = jnp.argmin(by_q, axis=-1)[:, None, None]
    pick = lambda x: jnp.take_along_axis(x, worst, axis=1)[:, 0]
    r, d = (robust.chosen_by(by_q, x) for x in (reward, terminated))
    return pick(obs), r, d, pick(q)


def bounded(target: jax.Array, reward_per_step: float, gamma: jax.Array) -> jax.Array:
    """``target`` clipped to the values a return can take: between 0 and
    ``reward_per_step / (1 - gamma)`` (a task's :class:`~robust_options.envs.TaskSpec`).

    A Q-value outside that range is an estimation error; clipping the target stops
    bootstrapped errors from compounding (values at models never acted in are learnt from
    one-step backups alone).
    """
    ceiling = reward_per_step / (1.0 - gamma)
    return jnp.clip(target, jnp.minimum(0.0, ceiling), jnp.maximum(0.0, ceiling))


def q_of_actions(q: jax.Array, actions: jax.Array) -> jax.Array:
    """``Q(s, a)`` of the taken actions, read with a one-hot product.

    Not a gather: its gradient (a scatter) costs more than the rest of the backward pass
    on CPU.
    """
    return jnp.sum(q * jax.nn.one_hot(actions, q.shape[-1], dtype=q.dtype), axis=-1)


def huber_td_loss(
    q: jax.Array, actions: jax.Array, target: jax.Array, delta: jax.Array
) -> jax.Array:
    """Mean Huber loss between ``Q(s, a)`` and the (constant) target ``y``."""
    return optax.huber_loss(q_of_actions(q, actions), target, delta=delta).mean()
