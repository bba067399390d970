"""Acting: every task's environments, epsilon-greedy, in the models their nature holds.

Each task steps ``num_envs`` environments per scan step, each in the model its task's
nature (:mod:`robust_options.nature`) holds for it: the nominal one, one drawn at every
reset (uniformly from the set or its box, or the worst recent one), a fixed one; or, for
the per-step adversary, the model it picks inside each step. An episode's end draws the
next model first, then resets in it, as in every family. Each step's transitions go to
the task's replay buffer with the physical state, so a robust target can step every
model from it.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from robust_options import envs, nature, robust
from robust_options.qlearning import replay
from robust_options.qlearning.agent import Agent
from robust_options.qlearning.layout import by_task, rows, split_keys, stack, task_slice
from robust_options.qlearning.replay import ToldTransition, Transition
from robust_options.qlearning.state import RunnerState


def start(
    agent: Agent, key: jax.Array, hp: Any
) -> tuple[tuple[nature.NatureState, ...], envs.EnvState]:
    """Every task's first models and its environments reset in them (task-major rows)."""
    starts = [
        nature.start_task(task_nature, env, jax.random.fold_in(key, k), hp)
        for k, (task_nature, env) in enumerate(zip(agent.natures, agent.envs, strict=True))
    ]
    return tuple(s[0] for s in starts), rows(stack([s[2] for s in starts]))


def env_step(
    agent: Agent,
    task: int,
    q_params: Any,
    eps: jax.Array,
    state: envs.EnvState,
    params: Any,
    act_key: jax.Array,
    gamma: jax.Array,
) -> tuple[Transition, envs.EnvState, jax.Array, jax.Array]:
    """One epsilon-greedy step of one environment of ``task``, no reset: its transition,
    the state reached, reward and done. Against a per-step adversary the step is taken in
    the model :func:`adversarial_model` picks."""
    obs = agent.observe(task, state.physics, params)
    action = agent.act(q_params, task, obs, act_key, eps, params)
    if agent.config.switches.nature == "per-step":
        params = adversarial_model(agent, task, q_params, state.physics, action, gamma)
    _, new_state, reward, terminated, truncated = agent.envs[task].step_env(state, action, params)
    item = Transition(
        state=state.physics,
        action=action.astype(jnp.int32),
        reward=reward,
        terminated=terminated,
        next_state=new_state.physics,
    )
    if agent.config.switches.privileged:
        item = ToldTransition(**vars(item), omega=agent.omega(task, params))
    return item, new_state, reward, terminated | truncated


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


def collect(agent: Agent, runner: RunnerState, key: jax.Array, active: jax.Array) -> RunnerState:
    """One epsilon-greedy env step in every environment of every active task.

    Stores every environment's transition; env steps and episodes count over the
    environments. Finished episodes enter the recent-return window in environment order
    and their held model's recent return (:func:`robust_options.nature.end_episodes`),
    which then draws each one's next model and resets it there.
    """
    act_key, nature_key = jax.random.split(key)
    c, hp = agent.config, runner.hyperparams
    eps = agent.epsilon(runner.step * c.num_envs, hp)
    env_state = by_task(runner.env_state, agent.num_tasks)
    before = by_task(runner.running_return, agent.num_tasks)
    items, states, returns, natures, finished = [], [], [], [], []
    for k, (task_nature, ns) in enumerate(zip(agent.natures, runner.nature, strict=True)):
        step = jax.vmap(lambda *a, k=k: env_step(agent, k, *a), in_axes=(None, None, 0, 0, 0, None))
        keys = split_keys(jax.random.fold_in(act_key, k), c.num_envs)
        item, reached, reward, done = step(
            runner.params, eps, task_slice(env_state, k), ns.params, keys, hp.gamma
        )
        ret, ended = before[k] + reward, done & active[k]
        ns, reached, _ = nature.end_episodes(
            task_nature,
            ns,
            agent.envs[k],
            reached,
            None,
            ret,
            ended,
            jax.random.fold_in(nature_key, k),
            hp,
            c.return_window,
        )
        acting = jnp.full((c.num_envs,), active[k])
        states.append(nature.where_rows(acting, reached, task_slice(env_state, k)))
        items.append(item)
        natures.append(ns)
        finished.append(ended)
        returns.append(jnp.where(active[k], ret, before[k]))
    finished, ret = jnp.stack(finished), jnp.stack(returns)
    ring = jax.vmap(nature.push_returns)(runner.recent_returns, runner.episodes, ret, finished)
    return runner.replace(
        buffer=replay.extend(runner.buffer, stack(items), active),
        env_state=rows(stack(states)),
        nature=tuple(natures),
        running_return=rows(jnp.where(finished, 0.0, ret)),
        recent_returns=ring,
        episodes=runner.episodes + jnp.sum(finished, axis=1),
        env_steps=runner.env_steps + active * c.num_envs,
    )
