"""The TD update of the deep agents: targets over the uncertainty set, loss, gradient step.

For a replayed transition ``(s, a)`` of task ``k`` the target backs up
``r_p + gamma (1 - terminated_p) V(s'_p)`` with ``s'_p = transition(s, a, p)`` in:

* the stored outcome only (``"nominal"``: DQN, Option-DQN, domain randomisation);
* every model of the set, reduced (``"min"``: RO-DQN; ``"mean"``, ``"cvar"``,
  ``"contamination"``, ``"double"``: :mod:`robust_options.robust`'s softer reductions);
* one model drawn from the set per transition, with no reduction (``"per-model"``): the
  episode-static agent, whose Q-network also takes the model's ``omega``, learns
  ``Q(s, a, omega)`` toward ``r_w + gamma (1 - d_w) max_a' Q_target(s'_w, a', omega_w)``.

A task's set may be a box (a continuous set, held as :func:`~.config.box_points`): the
``"min"`` target then searches it by projected gradient through the dynamics, and the
per-model target draws ``omega`` uniformly from it.

One target-network pass (and one online pass where the target needs it) serves every task
and model (``QNetwork.grouped``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from robust_options import envs, robust
from robust_options.deep import targets
from robust_options.deep.config import Hyperparams, box_of
from robust_options.deep.layout import task_slice
from robust_options.deep.learner import QLearner
from robust_options.deep.network import keep_heads
from robust_options.deep.replay import Transition
from robust_options.envs.uncertainty import Box

Outcome = tuple[jax.Array, jax.Array, jax.Array]  # network inputs of s', reward, terminated


@dataclasses.dataclass(frozen=True)
class TDLearner(QLearner):
    """:class:`QLearner` plus the TD targets, the loss and the update."""

    def box(self, task: int) -> Box | None:
        """``task``'s box, if its set is a box's points (:func:`~.config.box_of`)."""
        return box_of(self.uncertainty[task])

    def drawn_models(self, task: int, key: jax.Array, n: int) -> jax.Array:
        """``n`` models drawn uniformly from ``task``'s set (the per-model target): indices
        into a finite set; in a box, unit coordinates ``(n, d)`` (uniform in the box)."""
        key = jax.random.fold_in(key, task)
        made = self.box(task)
        if made is not None:
            return jax.random.uniform(key, (n, made.dims))
        return jax.random.randint(key, (n,), 0, len(self.uncertainty[task]))

    def drawn_params(self, task: int, drawn: jax.Array) -> Any:
        """The params of the models :meth:`drawn_models` drew (leading axis: draws)."""
        made = self.box(task)
        if made is not None:
            return made.params_at(made.from_unit(drawn))
        return jax.tree.map(lambda x: x[drawn], self.uncertainty[task].params)

    def next_outcomes(self, task: int, batch: Transition, drawn: jax.Array | None) -> Outcome:
        """What ``task``'s batch bootstraps from: ``(B, ...)`` for the nominal and
        per-model targets, ``(B, K, ...)`` over the set (``K + 1``, the stored outcome
        last, for ``"contamination"``)."""
        kind, c = self.config.switches.target, self.config
        if kind == "nominal":
            obs = self.observe(task, batch.next_state, self.nominal(task))
            return obs, batch.reward, batch.terminated
        env, models = self.envs[task], self.uncertainty[task].params
        observed = (batch.reward, batch.terminated) if c.nominal_reward_termination else None
        if kind == "per-model":
            chosen = self.drawn_params(task, drawn)  # one model per transition
            s_next, reward, terminated = targets.drawn_outcomes(env, batch, chosen, observed)
            obs = jax.vmap(lambda s, p: self.observe(task, s, p))(s_next, chosen)
            return jnp.concatenate([obs, self.omega(task, chosen)], -1), reward, terminated
        s_next, reward, terminated = targets.set_outcomes(env, batch, models, observed)
        observe = lambda s, p: self.observe(task, s, p)
        obs = jax.vmap(observe, in_axes=(1, 0), out_axes=1)(s_next, models)
        if kind == "contamination":  # the stored outcome, last
            stored = self.observe(task, batch.next_state, self.nominal(task))
            last = lambda x, y: jnp.concatenate([x, y[:, None]], axis=1)
            obs, reward = last(obs, stored), last(reward, batch.reward)
            terminated = last(terminated, batch.terminated)
        return obs, reward, terminated

    def reduce(self, y: jax.Array, hp: Hyperparams) -> jax.Array:
        """The target from the per-model backups ``y`` (last axis models), as ``target`` says."""
        kind = self.config.switches.target
        if kind in ("nominal", "per-model", "double"):  # one backup per transition already
            return y
        if kind == "cvar":
            return robust.cvar(y, hp.cvar_alpha)
        if kind == "contamination":
            return robust.contaminated(y[..., -1], y[..., :-1], hp.contamination)
        return robust.REDUCTIONS[kind](y, axis=-1)

    def td_targets(
        self,
        target_params: Any,
        tasks: Sequence[int],
        batches: Sequence[Transition],
        hp: Hyperparams,
        online_params: Any,
        drawn: Sequence[jax.Array | None] | None = None,
    ) -> list[jax.Array]:
        """The TD target of every transition of each task's batch.

        ``drawn``: per task, the model index of each transition (per-model target only).
        """
        drawn = [None] * len(tasks) if drawn is None else drawn
        if self.config.switches.target == "min" and any(self.box(k) is not None for k in tasks):
            return self.box_min_split(target_params, tasks, batches, hp, online_params)
        outcomes = [
            self.next_outcomes(k, b, m) for k, b, m in zip(tasks, batches, drawn, strict=True)
        ]
        if self.config.switches.target == "double":  # one online pass over every model
            q_all = self.q_grouped(online_params, tasks, [o for o, _, _ in outcomes])
            chosen = [
                targets.worst_by(o, q, hp.gamma) for o, q in zip(outcomes, q_all, strict=True)
            ]
            outcomes, q_online = [c[:3] for c in chosen], [c[3] for c in chosen]
        elif self.config.double_dqn:
            q_online = self.q_grouped(online_params, tasks, [o for o, _, _ in outcomes])
        else:
            q_online = [None] * len(outcomes)
        q_target = self.q_grouped(target_params, tasks, [o for o, _, _ in outcomes])
        out = []
        for (_, reward, terminated), qt, qo in zip(outcomes, q_target, q_online, strict=True):
            picked = qo if self.config.double_dqn else None
            y = robust.backup(reward, terminated, targets.greedy_value(qt, picked), hp.gamma)
            out.append(self.reduce(y, hp))
        return [self.bound(k, y, hp) for k, y in zip(tasks, out, strict=True)]

    def bound(self, task: int, y: jax.Array, hp: Hyperparams) -> jax.Array:
        """``y``, clipped to ``task``'s possible returns when ``bounded_targets`` is on."""
        if not self.config.bounded_targets:
            return y
        return targets.bounded(y, envs.TASKS[self.envs[task].name].reward_per_step, hp.gamma)

    def box_min_split(
        self,
        target_params: Any,
        tasks: Sequence[int],
        batches: Sequence[Transition],
        hp: Hyperparams,
        online_params: Any,
    ) -> list[jax.Array]:
        """:meth:`td_targets` of the robust min when some tasks' sets are boxes: theirs by
        :meth:`box_min_target`, the others' as over any finite set."""
        finite = [i for i, k in enumerate(tasks) if self.box(k) is None]
        out = {}
        if finite:
            rest = [tasks[i] for i in finite], [batches[i] for i in finite]
            ys = self.td_targets(target_params, *rest, hp, online_params)
            out = dict(zip(finite, ys, strict=True))
        for i, (k, b) in enumerate(zip(tasks, batches, strict=True)):
            if i not in out:
                out[i] = self.bound(
                    k, self.box_min_target(target_params, k, b, hp, online_params), hp
                )
        return [out[i] for i in range(len(tasks))]

    def box_min_target(
        self, target_params: Any, task: int, batch: Transition, hp: Hyperparams, online_params: Any
    ) -> jax.Array:
        """The robust min over ``task``'s box of each transition of its batch, ``(B,)``
        (:func:`~.targets.box_min_targets`), with ``V(s') = max_a' Q_target(s', a')`` (or
        double DQN's), searched from the points the agent holds of the box (so never
        above their min)."""
        c, made = self.config, self.box(task)

        def next_value(s_next: jax.Array, params: Any) -> jax.Array:
            obs = self.observe(task, s_next, params)
            online = self.q_values(online_params, task, obs) if c.double_dqn else None
            return targets.greedy_value(self.q_values(target_params, task, obs), online)

        held = self.uncertainty[task].values
        held = np.stack([held[n] for n in made.fields], axis=-1)  # float64: exact at the ends
        starts = (held - made.lows) / (made.highs - made.lows)
        observed = (batch.reward, batch.terminated) if c.nominal_reward_termination else None
        env = self.envs[task]
        return targets.box_min_targets(
            env, batch, made, next_value, hp.gamma, starts, c.box_steps, observed
        )

    def td_target(
        self,
        target_params: Any,
        task: int,
        batch: Transition,
        hp: Hyperparams,
        online_params: Any,
        drawn: jax.Array | None = None,
    ) -> jax.Array:
        """:meth:`td_targets` of one task's batch."""
        return self.td_targets(target_params, [task], [batch], hp, online_params, [drawn])[0]

    def loss_inputs(self, task: int, batch: Transition, drawn: jax.Array | None) -> jax.Array:
        """The network inputs of the replayed states (with ``omega`` of the drawn models)."""
        obs = self.observe(task, batch.state, self.nominal(task))
        if not self.config.switches.model_input:
            return obs
        chosen = self.drawn_params(task, drawn)
        return jnp.concatenate([obs, self.omega(task, chosen)], axis=-1)

    def loss(
        self,
        params: Any,
        inputs: Sequence[jax.Array],
        actions: jax.Array,
        target: jax.Array,
        hp: Hyperparams,
        training: jax.Array | None = None,
    ) -> jax.Array:
        """Sum over tasks (those ``training``, one bool per task, if given) of each head's
        mean Huber TD loss (one trunk pass for all)."""
        tasks = range(self.num_tasks)
        q = self.q_grouped(params, tasks, inputs)
        losses = [targets.huber_td_loss(q[k], actions[k], target[k], hp.huber_delta) for k in tasks]
        if training is None:
            return sum(losses)
        return sum(jnp.where(training[k], loss, 0.0) for k, loss in enumerate(losses))

    def task_loss(
        self, params: Any, task: int, batch: Transition, target: jax.Array, hp: Hyperparams
    ) -> jax.Array:
        """Mean Huber TD loss of ``task``'s head alone on a batch of that task's transitions."""
        q = self.q_values(params, task, self.observe(task, batch.state, self.nominal(task)))
        return targets.huber_td_loss(q, batch.action, target, hp.huber_delta)

    def update(
        self,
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

        The targets are computed first, outside the differentiated function: no gradient
        flows into them and autodiff never traces the (robust) target computation.
        ``training`` (one bool per task; default all) restricts the step to those tasks'
        losses, and leaves the heads no training task uses (their weights and Adam
        moments) exactly as they were: the alternating schedule trains the acting head.
        """
        tasks = range(self.num_tasks)
        batches = [task_slice(batch, k) for k in tasks]
        drawn = [None] * self.num_tasks
        if self.config.switches.target == "per-model":
            if key is None:
                raise ValueError("the per-model target draws models: update needs a key")
            drawn = [
                self.drawn_models(k, key, b.action.shape[0])
                for k, b in zip(tasks, batches, strict=True)
            ]
        target = jnp.stack(self.td_targets(target_params, tasks, batches, hp, params, drawn))
        inputs = [self.loss_inputs(k, b, m) for k, b, m in zip(tasks, batches, drawn, strict=True)]
        loss, grads = jax.value_and_grad(self.loss)(
            params, inputs, batch.action, target, hp, training
        )
        updates, new_opt_state = self.make_optimizer(hp).update(grads, opt_state, params)
        new_params = optax.apply_updates(params, updates)
        if training is None:
            return new_params, new_opt_state, loss
        heads = jnp.array([self.head(k) for k in tasks])
        used = jnp.zeros((self.network.num_heads,), bool).at[heads].max(training)
        return (
            keep_heads(new_params, params, ~used),
            keep_heads(new_opt_state, opt_state, ~used),
            loss,
        )
