"""The deep agents' run: a PureJaxRL-shaped ``init`` / ``run_chunk`` over a runner state.

By default training acts in every task *at once*, ``num_envs`` environments per task
stepped in lockstep, and each update trains every head on a batch of its own task's
transitions (``batch_size / num_tasks`` each), so no head's Adam moments go stale while
another task plays. ``schedule="alternate"`` is the paper's alternating optimisation
(:mod:`~robust_options.qlearning.schedule`).

:meth:`DQN.init` builds a :class:`~robust_options.qlearning.state.RunnerState`,
:meth:`DQN.run_chunk` is a ``lax.scan`` over ``chunk_length`` env steps, and
:meth:`DQN.train` is ``init`` plus every chunk; all three jit and vmap over seeds (and
configs: they take a traced :class:`~robust_options.qlearning.hyperparams.Hyperparams`), and a
run stopped between chunks resumes exactly from its runner state.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from robust_options.nature import recent_mean
from robust_options.qlearning import acting, adversary, replay, schedule
from robust_options.qlearning.agent import Agent
from robust_options.qlearning.config import DQNConfig, Hyperparams
from robust_options.qlearning.layout import is_due, split_keys
from robust_options.qlearning.network import QNetwork
from robust_options.qlearning.replay import ToldTransition, Transition
from robust_options.qlearning.state import RunnerState
from robust_options.qlearning.update import make_optimizer, update


@dataclasses.dataclass(frozen=True)
class DQN:
    """The training functions of one agent; build with :func:`robust_options.qlearning.make_train`.

    ``axis_name`` names the ``vmap`` axis over runs, if any (see :meth:`shared`).
    """

    agent: Agent
    axis_name: str | None = None

    @property
    def config(self) -> DQNConfig:
        """The agent's config."""
        return self.agent.config

    def shared(self, pred: jax.Array) -> jax.Array:
        """``pred``, or under ``jax.vmap(..., axis_name=self.axis_name)`` whether any run has it.

        A ``lax.cond`` whose predicate is batched becomes a ``select`` that runs both
        branches and copies the whole state (replay buffer included) every step; with a
        predicate shared over the runs it stays a ``cond``, and each run masks its own
        outcome (:meth:`learn_if`).
        """
        return pred if self.axis_name is None else jax.lax.pmax(pred, self.axis_name)

    def init(self, key: jax.Array, hyperparams: Hyperparams | None = None) -> RunnerState:
        """A fresh run (:func:`init_state`); ``hyperparams`` default to the config's."""
        hp = self.config.hyperparams() if hyperparams is None else hyperparams
        return init_state(self.agent, key, hp)

    def learn(self, runner: RunnerState, key: jax.Array) -> tuple[RunnerState, jax.Array]:
        """``updates_per_step`` updates, each on a fresh batch (each task's share from its
        own buffer), against the same target network; their mean loss. When alternating,
        only the heads of the tasks whose turn it is now (:func:`~.schedule.acting`) learn:
        after an episode ends, the next task's (:mod:`~robust_options.qlearning.schedule`)."""
        c = self.config
        training = schedule.acting(c, runner) if c.schedule == "alternate" else None

        def one(runner: RunnerState, key: jax.Array) -> tuple[RunnerState, jax.Array]:
            batch = replay.sample(runner.buffer, key, c.batch_size // self.agent.num_tasks)
            model_key = jax.random.fold_in(key, 1)  # the per-model target's draws
            params, opt_state, loss = update(
                self.agent,
                runner.params,
                runner.target_params,
                runner.opt_state,
                batch,
                runner.hyperparams,
                model_key,
                training,
            )
            return runner.replace(
                params=params, opt_state=opt_state, updates=runner.updates + 1
            ), loss

        runner, losses = jax.lax.scan(one, runner, split_keys(key, c.updates_per_step))
        return runner, jnp.mean(losses)

    def learn_if(
        self, runner: RunnerState, key: jax.Array, updated: jax.Array
    ) -> tuple[RunnerState, jax.Array]:
        """:meth:`learn` where ``updated``; the loss, or 0 where not."""
        learned, loss = jax.lax.cond(
            self.shared(updated),
            lambda r: self.learn(r, key),
            lambda r: (r, jnp.float32(0.0)),
            runner,
        )
        if self.axis_name is None:
            return learned, loss
        pick = lambda new, old: jax.tree.map(lambda n, o: jnp.where(updated, n, o), new, old)
        learned = runner.replace(
            params=pick(learned.params, runner.params),
            opt_state=pick(learned.opt_state, runner.opt_state),
            updates=jnp.where(updated, learned.updates, runner.updates),
        )
        return learned, jnp.where(updated, loss, 0.0)

    def step(self, runner: RunnerState) -> tuple[RunnerState, tuple[jax.Array, jax.Array]]:
        """One scan step: collect, then maybe update and refresh the target network.

        Returns the new state and ``(loss, updated)``. Once every task has spent its episode
        budget the step leaves the state unchanged by masking, not by a ``lax.cond``
        around it: a cond whose branches are given the replay buffers, one writing them
        and one not, copies them every step; the runner stops after the chunk in which
        every seed is done.
        """
        c = self.config
        active = schedule.acting(c, runner)
        alive = jnp.any(schedule.active(c, runner))
        key, collect_key, sample_key = jax.random.split(jax.random.wrap_key_data(runner.key), 3)
        t = runner.step + 1
        steps, before = t * c.num_envs, runner.step * c.num_envs  # env steps per task
        episodes_before = runner.episodes
        runner = acting.collect(self.agent, runner, collect_key, active)
        if c.schedule == "alternate":
            runner = runner.replace(acting_task=schedule.next_turn(c, runner, episodes_before))
        learning = alive & (steps >= c.learning_starts)
        updated = learning & is_due(steps, before, c.train_every)
        runner, loss = self.learn_if(runner, sample_key, updated)
        refresh = learning & is_due(steps, before, c.target_update_every)
        tau = runner.hyperparams.target_tau
        target = optax.incremental_update(runner.params, runner.target_params, tau)
        target = jax.tree.map(lambda n, o: jnp.where(refresh, n, o), target, runner.target_params)
        runner = runner.replace(
            target_params=target,
            step=jnp.where(alive, t, runner.step),
            key=jnp.where(alive, jax.random.key_data(key), runner.key),
        )
        return runner, (loss, updated)

    def run_chunk(self, runner: RunnerState) -> tuple[RunnerState, dict[str, jax.Array]]:
        """``chunk_length`` env steps per task; the chunk's metrics (:func:`chunk_metrics`)."""
        if adversary.enabled(self.agent):
            runner = adversary.extend(self.agent, runner)
        start = runner.step
        runner, (losses, updated) = jax.lax.scan(
            lambda r, _: self.step(r), runner, None, self.config.scan_steps
        )
        return runner, chunk_metrics(self, runner, start, losses, updated)

    def train(
        self, key: jax.Array, hyperparams: Hyperparams | None = None
    ) -> tuple[RunnerState, dict[str, jax.Array]]:
        """The whole run: ``init`` and ``num_chunks`` chunks; metrics have a chunk axis."""
        return jax.lax.scan(
            lambda r, _: self.run_chunk(r),
            self.init(key, hyperparams),
            None,
            self.config.num_chunks,
        )


def init_state(agent: Agent, key: jax.Array, hp: Hyperparams) -> RunnerState:
    """A fresh run: network, optimiser, empty buffers, and one reset per environment.

    ``hp`` is stored in the state, which every later step reads it from.
    """
    c = agent.config
    net_key, nature_key, run_key = jax.random.split(key, 3)
    dummy = jnp.zeros((agent.input_size + agent.omega_size,), jnp.float32)
    params = agent.network.init(net_key, dummy, method=QNetwork.all_heads)
    natures, env_state = acting.start(agent, nature_key, hp)
    s = env_state.physics[0]
    example = Transition(
        state=s, action=jnp.int32(0), reward=jnp.float32(0), terminated=False, next_state=s
    )
    if c.switches.privileged:
        example = ToldTransition(**vars(example), omega=jnp.zeros((agent.omega_size,)))
    zeros = jnp.zeros((agent.num_tasks,), jnp.int32)
    return RunnerState(
        params=params,
        target_params=params,
        opt_state=make_optimizer(c, hp).init(params),
        buffer=replay.init(example, agent.num_tasks, c.buffer_size),
        env_state=env_state,
        nature=natures,
        acting_task=jnp.int32(0),
        running_return=jnp.zeros((agent.num_tasks * c.num_envs,), jnp.float32),
        recent_returns=jnp.zeros((agent.num_tasks, c.return_window), jnp.float32),
        episodes=zeros,
        env_steps=zeros,
        step=jnp.int32(0),
        updates=jnp.int32(0),
        key=jax.random.key_data(run_key),
        hyperparams=hp,
    )


def chunk_metrics(
    dqn: DQN, runner: RunnerState, start: jax.Array, losses: jax.Array, updated: jax.Array
) -> dict[str, jax.Array]:
    """A chunk's metrics (:data:`~robust_options.algorithm.METRICS`; per-task entries have a
    task axis).

    ``env_steps`` and ``episodes`` (cumulative, per task), ``episode_return`` (mean of the
    last ``return_window`` episodes per task; NaN before the first), ``loss`` (mean over
    the chunk's updates; NaN if none), ``updates``, ``epsilon``, ``nonfinite_loss`` (an
    update's loss was NaN or inf), ``first_nonfinite_step`` (its env step per task, -1 if
    none) and ``done`` (every task has spent its budget).
    """
    c, agent = dqn.config, dqn.agent
    bad = updated & ~jnp.isfinite(losses)
    steps = (start + 1 + jnp.arange(c.scan_steps)) * c.num_envs
    num_updates = jnp.sum(updated)
    t_max = jnp.iinfo(jnp.int32).max
    return {
        "env_steps": runner.env_steps,
        "episodes": runner.episodes,
        "episode_return": jax.vmap(recent_mean)(runner.recent_returns, runner.episodes),
        "loss": jnp.where(
            num_updates > 0, jnp.sum(jnp.where(updated, losses, 0.0)) / num_updates, jnp.nan
        ),
        "updates": runner.updates,
        "epsilon": agent.epsilon(runner.step * c.num_envs, runner.hyperparams),
        "nonfinite_loss": jnp.any(bad),
        "first_nonfinite_step": jnp.where(jnp.any(bad), jnp.min(jnp.where(bad, steps, t_max)), -1),
        "done": ~jnp.any(schedule.active(c, runner)),
    }
