"""Acting: every task's environments, epsilon-greedy, in the nominal or a drawn model.

Each task steps ``num_envs`` environments per scan step, in the model of its uncertainty
set that the config's nature picks (:class:`~robust_options.qlearning.switches.Switches`): the
nominal one, one drawn at every reset (uniformly, or the worst recent one), a fixed one,
or the one a per-step adversary picks. Over a box the uniform draws come from the box
itself, not its held points (:func:`draw_units`). Each step's transitions go to the task's
replay buffer with the physical state, so a robust target can step every model from it.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from robust_options import envs, robust
from robust_options.envs.boxes import Box, box_of
from robust_options.qlearning import replay
from robust_options.qlearning.agent import Agent
from robust_options.qlearning.config import Hyperparams
from robust_options.qlearning.layout import by_task, rows, split_keys, stack, task_slice
from robust_options.qlearning.replay import ToldTransition, Transition
from robust_options.qlearning.state import RunnerState

# The model index of an environment acting at its box draw (``RunnerState.model_unit``),
# not at a held point: its episodes are credited to no held point (a one-hot of -1 is 0).
AT_DRAW = -1


def drawn_box(agent: Agent, task: int) -> Box | None:
    """The box ``task``'s uniform draws come from: its set's box under the ``"uniform"``
    and ``"worst"`` natures; ``None`` for a finite set or a nature that draws no model."""
    if agent.config.switches.nature not in ("uniform", "worst"):
        return None
    return box_of(agent.uncertainty[task])


def draw_width(agent: Agent) -> int:
    """Columns of ``RunnerState.model_unit``: the most fields a drawn box varies (0: none)."""
    boxes = [drawn_box(agent, k) for k in range(agent.num_tasks)]
    return max((b.dims for b in boxes if b is not None), default=0)


def acting_params(
    agent: Agent, task: int, model: jax.Array, unit: jax.Array | None = None
) -> tuple[Any, int | None]:
    """The models ``task``'s environments act in, and their ``vmap`` axis.

    ``model`` holds one index per environment, ``unit`` (over a drawn box,
    :func:`drawn_box`) its box draw's unit coordinates. The nominal nature (and the
    per-step one, which swaps models inside the step): the one unbatched nominal model
    (axis ``None``); the others: model ``model[j]`` of the set for environment ``j``, or
    the box's model at ``unit[j]`` where ``model[j]`` is :data:`AT_DRAW`.
    """
    if not agent.config.switches.randomised:
        return agent.nominal(task), None
    held = jax.tree.map(lambda x: x[model], agent.uncertainty[task].params)
    made = drawn_box(agent, task)
    if made is None:
        return held, 0
    return _where_rows(model != AT_DRAW, held, made.at_unit(unit[:, : made.dims])), 0


def draw_models(
    agent: Agent,
    key: jax.Array,
    model_return: jax.Array,
    model_episodes: jax.Array,
    hp: Hyperparams,
) -> jax.Array:
    """The model index each environment acts in next, task-major, by the config's nature.

    ``model_return`` and ``model_episodes`` (``(num_tasks, max set size)``, from
    :func:`record_returns`) are what the ``"worst"`` nature knows of each held model. Over
    a drawn box (:func:`drawn_box`) a uniform draw is :data:`AT_DRAW`, the point
    :func:`draw_units` draws from the same ``key``.
    """
    nature, n = agent.config.switches.nature, agent.config.num_envs
    size = agent.num_tasks * n
    if not agent.config.switches.randomised:
        return jnp.zeros((size,), jnp.int32)  # the nominal model is the set's first
    if nature == "fixed":
        return jnp.full((size,), hp.acting_model.astype(jnp.int32))
    draws = []
    for k, u in enumerate(agent.uncertainty):
        task_key = jax.random.fold_in(key, k)
        m = len(u)
        if drawn_box(agent, k) is not None:
            draw = jnp.full((n,), AT_DRAW, jnp.int32)  # at its unit draw, uniform in the box
        else:
            uniform = lambda env_key, m=m: jax.random.randint(env_key, (), 0, m)
            draw = jax.vmap(uniform)(split_keys(task_key, n))
        if nature == "worst":
            worst_key, _ = jax.random.split(jax.random.fold_in(task_key, 1))
            worst = worst_model(model_return[k, :m], model_episodes[k, :m], worst_key)
            draw = jnp.where(worst_share(key, k, n, hp.worst_model_rate), worst, draw)
        draws.append(draw)
    return jnp.concatenate(draws)


def worst_share(key: jax.Array, task: int, n: int, rate: jax.Array) -> jax.Array:
    """Which of ``task``'s ``n`` environments the ``"worst"`` nature sends to its worst
    models at this draw (:func:`draw_models`' ``key``), each with probability ``rate``."""
    _, pick_key = jax.random.split(jax.random.fold_in(jax.random.fold_in(key, task), 1))
    return jax.random.uniform(pick_key, (n,)) < rate


def found_draws(
    agent: Agent, key: jax.Array, model: jax.Array, unit: jax.Array, runner: RunnerState
) -> tuple[jax.Array, jax.Array]:
    """:func:`draw_models`' and :func:`draw_units`' draws (same ``key``) with the worst
    share (:func:`worst_share`) of each task whose adversary has found models
    (:mod:`~robust_options.qlearning.adversary`) acting at one of them, drawn uniformly
    (:data:`AT_DRAW`, at its unit coordinates); the others as drawn."""
    n, rate = agent.config.num_envs, runner.hyperparams.worst_model_rate
    picked, chosen = [], []
    for k in range(agent.num_tasks):
        count = runner.found_count[k]
        picked.append(worst_share(key, k, n, rate) & (count > 0))
        row_key = jax.random.fold_in(jax.random.fold_in(key, k), 5)
        chosen.append(runner.found_unit[k, jax.random.randint(row_key, (n,), 0, count.clip(1))])
    picked = jnp.concatenate(picked)
    return jnp.where(picked, AT_DRAW, model), _where_rows(picked, jnp.concatenate(chosen), unit)


def draw_units(agent: Agent, key: jax.Array) -> jax.Array | None:
    """Each environment's next box draw, ``(num_tasks * num_envs, draw_width)`` unit
    coordinates uniform in ``[0, 1]^d`` for a task with a drawn box (zeros past its ``d``
    and for the other tasks); ``None`` where no task draws from a box.

    Drawn at every reset beside :func:`draw_models` (same ``key``, keys of their own), and
    acted at where that gives :data:`AT_DRAW`.
    """
    width, n = draw_width(agent), agent.config.num_envs
    if width == 0:
        return None
    units = []
    for k in range(agent.num_tasks):
        made = drawn_box(agent, k)
        dims = 0 if made is None else made.dims
        unit_key = jax.random.fold_in(jax.random.fold_in(key, k), 2)
        drawn = jax.random.uniform(unit_key, (n, dims))
        units.append(jnp.pad(drawn, ((0, 0), (0, width - dims))))
    return jnp.concatenate(units)


def worst_model(mean_return: jax.Array, episodes: jax.Array, key: jax.Array) -> jax.Array:
    """The model with the lowest recent mean return; unvisited ones count as worst; ties
    are broken uniformly at random (``key``)."""
    score = jnp.where(episodes > 0, mean_return, -jnp.inf)
    order = jax.random.permutation(key, score.shape[0])
    return order[jnp.argmin(score[order])]


def record_returns(
    mean_return: jax.Array,
    episodes: jax.Array,
    model: jax.Array,
    ret: jax.Array,
    finished: jax.Array,
    window: int,
) -> tuple[jax.Array, jax.Array]:
    """Each task's per-model recent mean return, after the episodes that just finished.

    ``mean_return``, ``episodes``: ``(num_tasks, K)``; ``model``, ``ret``, ``finished``:
    ``(num_tasks, num_envs)``, the model each environment acted in, its episode's return
    and whether it finished. The mean is exact over a model's first ``window`` episodes,
    then an exponential average of rate ``1 / window`` (episodes finishing together count
    as their mean, weighted by their number).
    """
    hits = jax.nn.one_hot(model, mean_return.shape[1]) * finished[..., None]  # (T, n, K)
    count = jnp.sum(hits, axis=1)
    batch_mean = jnp.sum(hits * ret[..., None], axis=1) / jnp.maximum(count, 1.0)
    episodes = episodes + count.astype(episodes.dtype)
    rate = jnp.minimum(count / jnp.maximum(jnp.minimum(episodes, window), 1), 1.0)
    return mean_return + rate * (batch_mean - mean_return), episodes


def reset(
    agent: Agent, key: jax.Array, model: jax.Array, unit: jax.Array | None = None
) -> envs.EnvState:
    """A freshly reset state of every environment of every task (task-major rows), in
    the models ``model`` and ``unit`` pick (:func:`acting_params`)."""
    n, unit = agent.config.num_envs, by_task(unit, agent.num_tasks)
    states = []
    for k, env in enumerate(agent.envs):
        models, axis = acting_params(agent, k, model[k * n : (k + 1) * n], task_slice(unit, k))
        keys = split_keys(jax.random.fold_in(key, k), n)
        states.append(jax.vmap(env.reset, in_axes=(0, axis))(keys, models)[1])
    return rows(stack(states))


def env_step(
    agent: Agent,
    task: int,
    q_params: Any,
    eps: jax.Array,
    state: envs.EnvState,
    params: Any,
    act_key: jax.Array,
    env_key: jax.Array,
    gamma: jax.Array,
) -> tuple[Transition, envs.EnvState, jax.Array, jax.Array]:
    """One epsilon-greedy step of one environment of ``task``: its transition, new state
    (auto-reset), reward and done. Against a per-step adversary the step is taken in the
    model :func:`adversarial_model` picks."""
    obs = agent.observe(task, state.physics, params)
    action = agent.act(q_params, task, obs, act_key, eps, params)
    if agent.config.switches.nature == "per-step":
        params = adversarial_model(agent, task, q_params, state.physics, action, gamma)
    _, new_state, reward, done, info = agent.envs[task].step(env_key, state, action, params)
    item = Transition(
        state=state.physics,
        action=action.astype(jnp.int32),
        reward=reward,
        terminated=info["terminated"],
        next_state=info["final_state"].physics,
    )
    if agent.config.switches.privileged:
        item = ToldTransition(**vars(item), omega=agent.omega(task, params))
    return item, new_state, reward, done


def adversarial_model(
    agent: Agent, task: int, q_params: Any, s: jax.Array, action: jax.Array, gamma: jax.Array
) -> Any:
    """The model of ``task``'s set a per-step nature picks for ``(s, a)``: the one whose
    outcome minimises the agent's own backup ``r_p + gamma (1 - d_p) max_a' Q(s'_p, a')``.

    This is the model the robust target's ``min`` takes, applied while acting: nature may
    switch models at every step (an (s,a)-rectangular adversary).
    """
    models = agent.uncertainty[task].params
    s_next, reward, terminated = robust.model_outcomes(agent.envs[task], s, action, models)
    obs = jax.vmap(lambda x, p: agent.observe(task, x, p))(s_next, models)
    value = jnp.max(agent.policy_q(q_params, task, obs), axis=-1)
    worst = jnp.argmin(robust.backup(reward, terminated, value, gamma))
    return jax.tree.map(lambda x: x[worst], models)


def _where_rows(mask: jax.Array, new: Any, old: Any) -> Any:
    """``new`` in the rows where ``mask`` (one entry per leading row) holds, else ``old``."""
    return jax.tree.map(
        lambda n, o: jnp.where(mask.reshape(mask.shape + (1,) * (n.ndim - 1)), n, o), new, old
    )


def collect(agent: Agent, runner: RunnerState, key: jax.Array, active: jax.Array) -> RunnerState:
    """One epsilon-greedy env step in every environment of every active task.

    Stores every environment's transition; env steps and episodes count over the
    environments. Episodes finished in the same step enter the recent-return window in
    environment order, and the per-model returns of the held model they acted in (an
    episode at a box draw, :data:`AT_DRAW`, is credited to none).
    """
    act_key, env_key, model_key = jax.random.split(key, 3)
    c, num_tasks = agent.config, agent.num_tasks
    eps = agent.epsilon(runner.step * c.num_envs, runner.hyperparams)
    env_state, model = by_task(runner.env_state, num_tasks), by_task(runner.model, num_tasks)
    unit = by_task(runner.model_unit, num_tasks)
    outcomes = []
    for k in range(num_tasks):
        models, axis = acting_params(agent, k, model[k], task_slice(unit, k))
        keys = [split_keys(jax.random.fold_in(x, k), c.num_envs) for x in (act_key, env_key)]
        step = jax.vmap(
            lambda *a, k=k: env_step(agent, k, *a), in_axes=(None, None, 0, axis, 0, 0, None)
        )
        gamma = runner.hyperparams.gamma
        outcomes.append(step(runner.params, eps, task_slice(env_state, k), models, *keys, gamma))
    items, new_state, reward, done = stack(outcomes)
    finished = done & active[:, None]  # (num_tasks, num_envs)
    before = by_task(runner.running_return, num_tasks)
    ret = before + reward
    nth = runner.episodes[:, None] + jnp.cumsum(finished, axis=1) - 1
    slot = jnp.where(finished, nth % c.return_window, c.return_window)  # else dropped
    running = jnp.where(active[:, None], ret, before)
    tasks = jnp.arange(num_tasks)[:, None]
    model_return, model_episodes = record_returns(
        runner.model_return, runner.model_episodes, model, ret, finished, c.return_window
    )
    drawn = draw_models(agent, model_key, model_return, model_episodes, runner.hyperparams)
    units = draw_units(agent, model_key)
    if runner.found_unit is not None:  # the in-training adversary's worst share
        drawn, units = found_draws(agent, model_key, drawn, units, runner)
    return runner.replace(
        buffer=replay.extend(runner.buffer, items, active),
        env_state=_where_rows(jnp.repeat(active, c.num_envs), rows(new_state), runner.env_state),
        model=jnp.where(rows(finished), drawn, runner.model),
        model_unit=_where_rows(rows(finished), units, runner.model_unit),
        model_return=model_return,
        model_episodes=model_episodes,
        running_return=rows(jnp.where(finished, 0.0, running)),
        recent_returns=runner.recent_returns.at[tasks, slot].set(ret, mode="drop"),
        episodes=runner.episodes + jnp.sum(finished, axis=1),
        env_steps=runner.env_steps + active * c.num_envs,
    )
