"""Deep ROPI's run: a PPO-style actor-critic under one jit (PureJaxRL's ``ppo.py`` shape).

Each iteration, in the order the data flows: every task's ``num_envs`` environments step
``num_steps`` times in the models its nature picks (:mod:`.acting`); the critic's one-step
backups (nominal, or robust over the set: :func:`.losses.robust_backups`) feed GAE; then
``num_epochs`` epochs of ``num_minibatches`` minibatches of PPO's clipped loss, each
minibatch holding every task's share, through the task's own heads. ``run_chunk`` scans
``chunk_iterations`` iterations, so a run checkpoints and resumes between chunks; all of
it jits and vmaps over seeds.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from robust_options import envs, robust
from robust_options.actor_critic import acting, losses
from robust_options.actor_critic import network as nets
from robust_options.actor_critic.acting import Normalizer, TaskState
from robust_options.actor_critic.config import ACConfig, Hyperparams
from robust_options.algorithm import Policy, memoryless
from robust_options.envs.sets import UncertaintySet
from robust_options.qlearning.network import pad_observation


@struct.dataclass
class ACState:
    """A run of one seed: network, optimiser, each task's environments, counters."""

    params: Any
    opt_state: Any
    tasks: tuple[TaskState, ...]
    iteration: jax.Array
    key: jax.Array  # raw key data (uint32), as the deep state keeps it
    hyperparams: Hyperparams


@struct.dataclass
class Rollout:
    """One task's iteration of data, ``(T, N, ...)``."""

    obs: jax.Array  # padded raw observations
    state: jax.Array  # physical states, for the robust backups
    action: jax.Array  # the policy's sample (unclipped)
    env_action: jax.Array  # what the environment was handed
    logp: jax.Array
    value: jax.Array
    reward: jax.Array
    terminated: jax.Array
    done: jax.Array
    next_obs: jax.Array  # padded observation reached, before any reset


@dataclasses.dataclass(frozen=True)
class PPO:
    """The training functions of one actor-critic agent; build with :func:`make_train`."""

    config: ACConfig
    sets: tuple[UncertaintySet, ...]

    @property
    def envs(self) -> tuple[envs.Environment, ...]:
        return tuple(envs.make(t) for t in self.config.tasks)

    @property
    def specs(self) -> tuple[nets.ActionSpec, ...]:
        return tuple(nets.action_spec(e) for e in self.envs)

    @property
    def input_size(self) -> int:
        return max(e.observation_size for e in self.envs)

    @property
    def network(self) -> nets.ActorCritic:
        c = self.config
        return nets.ActorCritic(self.specs, c.hidden_size, c.activation, c.head_layers)

    def optimizer(self, hp: Hyperparams) -> optax.GradientTransformation:
        c = self.config
        total = c.num_iterations * c.num_epochs * c.num_minibatches
        rate = (
            optax.linear_schedule(hp.learning_rate, 0.0, total) if c.anneal_lr else hp.learning_rate
        )
        return optax.chain(
            optax.clip_by_global_norm(hp.max_grad_norm), optax.adam(rate, eps=hp.adam_eps)
        )

    # ---- init -----------------------------------------------------------------------
    def init(self, key: jax.Array, hp: Hyperparams) -> ACState:
        net_key, task_key, run_key = jax.random.split(key, 3)
        params = self.network.init(
            net_key, jnp.zeros((self.input_size,)), method=nets.ActorCritic.all_heads
        )
        tasks = tuple(
            acting.init_task(
                self.config, env, model_set, self.input_size, jax.random.fold_in(task_key, k), hp
            )
            for k, (env, model_set) in enumerate(zip(self.envs, self.sets, strict=True))
        )
        return ACState(
            params=params,
            opt_state=self.optimizer(hp).init(params),
            tasks=tasks,
            iteration=jnp.int32(0),
            key=jax.random.key_data(run_key),
            hyperparams=hp,
        )

    # ---- acting -----------------------------------------------------------------------
    def inputs(self, obs: jax.Array, norm: Normalizer) -> jax.Array:
        """Network inputs of padded raw observations: normalised if the config says so."""
        return norm.apply(obs) if self.config.normalize_observations else obs

    def rollout(
        self, params: Any, task: int, ts: TaskState, key: jax.Array, hp: Hyperparams
    ) -> tuple[TaskState, Rollout]:
        """``num_steps`` steps of task ``task``'s environments."""
        env, spec, model_set = self.envs[task], self.specs[task], self.sets[task]
        log_std = params["params"][f"log_std_{task}"]
        norm = ts.normalizer

        def step(ts: TaskState, key: jax.Array) -> tuple[TaskState, Rollout]:
            act_key, env_key = jax.random.split(key)
            obs = pad_observation(ts.obs, self.input_size)
            out, value = self.network.apply(params, self.inputs(obs, norm), task)
            keys = jax.random.split(act_key, self.config.num_envs)
            action = jax.vmap(lambda k, o: nets.sample(k, o, log_std, spec))(keys, out)
            env_a = nets.env_action(action, spec)
            s = ts.env_state.physics
            ts, (next_obs, reward, terminated, done) = acting.step(
                self.config, env, model_set, ts, env_a, env_key, hp
            )
            row = Rollout(
                obs=obs,
                state=s,
                action=action,
                env_action=env_a,
                logp=nets.log_prob(out, log_std, action, spec),
                value=value,
                reward=reward,
                terminated=terminated,
                done=done,
                next_obs=pad_observation(next_obs, self.input_size),
            )
            return ts, row

        return jax.lax.scan(step, ts, jax.random.split(key, self.config.num_steps))

    # ---- update ---------------------------------------------------------------------------
    def loss(self, params: Any, batches: tuple, norms: tuple, hp) -> tuple[jax.Array, dict]:
        """The sum over tasks of each task's PPO loss on its minibatch."""
        total, stats = 0.0, []
        for task, ((data, adv, target, mask), norm) in enumerate(zip(batches, norms, strict=True)):
            spec, log_std = self.specs[task], params["params"][f"log_std_{task}"]
            out, value = self.network.apply(params, self.inputs(data.obs, norm), task)
            loss, info = losses.ppo_loss(
                nets.log_prob(out, log_std, data.action, spec), data.logp, adv,
                value, data.value, target, nets.entropy(out, log_std, spec), mask,
                hp.clip_eps, hp.vf_coef, hp.ent_coef,
            )  # fmt: skip
            total, stats = total + loss, [*stats, info]
        return total, jax.tree.map(lambda *x: jnp.stack(x), *stats)

    def update(self, state: ACState, batches: tuple, norms: tuple, key: jax.Array):
        """``num_epochs`` epochs over every task's iteration, in minibatches."""
        c, hp = self.config, state.hyperparams
        tx = self.optimizer(hp)
        flat = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), batches)

        def epoch(carry, key):
            shuffled = tuple(
                shuffled_minibatches(b, jax.random.fold_in(key, k), c.num_minibatches)
                for k, b in enumerate(flat)
            )

            def minibatch(carry, mb):
                params, opt_state = carry
                grad_fn = jax.value_and_grad(self.loss, has_aux=True)
                (loss, info), grads = grad_fn(params, mb, norms, hp)
                updates, opt_state = tx.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), (loss, info)

            return jax.lax.scan(minibatch, carry, shuffled)

        (params, opt_state), (loss, info) = jax.lax.scan(
            epoch, (state.params, state.opt_state), jax.random.split(key, c.num_epochs)
        )
        return state.replace(params=params, opt_state=opt_state), loss, info

    def iteration(self, state: ACState, _: Any = None) -> tuple[ACState, dict[str, jax.Array]]:
        """One PPO iteration: rollouts, targets, the update, the normalisers."""
        hp = state.hyperparams
        key, update_key, *task_keys = jax.random.split(
            jax.random.wrap_key_data(state.key), 2 + len(self.sets)
        )
        before, batches, tasks = state.tasks, [], []
        for k, ts in enumerate(before):
            new, data = self.rollout(state.params, k, ts, task_keys[k], hp)
            adv, target, mask = targets(self, state.params, k, data, ts, new, hp)
            batches.append((data, adv, target, mask))
            tasks.append(new)
        norms = tuple(ts.normalizer for ts in before)
        state, loss, info = self.update(state, tuple(batches), norms, update_key)
        if self.config.normalize_observations:
            tasks = [
                ts.replace(normalizer=ts.normalizer.update(batch[0].obs))
                for ts, batch in zip(tasks, batches, strict=True)
            ]
        state = state.replace(
            tasks=tuple(tasks), iteration=state.iteration + 1, key=jax.random.key_data(key)
        )
        return state, {
            "loss": jnp.mean(loss),
            "entropy": jnp.mean(info["entropy"], axis=(0, 1)),
            "value": jnp.stack([jnp.mean(b[0].value) for b in batches]),
        }

    def run_chunk(self, state: ACState) -> tuple[ACState, dict[str, jax.Array]]:
        """``chunk_iterations`` iterations; the chunk's metrics (:func:`chunk_metrics`)."""
        state, per = jax.lax.scan(self.iteration, state, None, self.config.chunk_iterations)
        return state, chunk_metrics(self.config, state, per)

    # ---- the learned policy ------------------------------------------------------------------
    def greedy_policy(self, state: ACState, task: int) -> Policy:
        """The most likely action, or the mean (clipped)."""
        spec, norm = self.specs[task], state.tasks[task].normalizer

        def policy(key: jax.Array, obs: jax.Array) -> jax.Array:
            del key
            out = self.network.apply(
                state.params, self.inputs(pad_observation(obs, self.input_size), norm), task,
                method="policy",
            )  # fmt: skip
            return nets.mode(out, spec)

        return memoryless(policy)


def targets(
    ppo: PPO, params: Any, task: int, data: Rollout, ts_before: TaskState, ts: TaskState, hp
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Task ``task``'s advantages, value targets and policy mask (EPOpt's episodes; else
    all) for the rollout ``data`` that took it from ``ts_before`` to ``ts``: the critic's
    one-step backups (nominal, or reduced over the set) through GAE."""
    c, env = ppo.config, ppo.envs[task]
    norm = ts_before.normalizer
    value = lambda obs: ppo.network.apply(params, ppo.inputs(obs, norm), task, method="value")
    scale, gamma = hp.reward_scale, hp.gamma
    nominal = robust.backup(scale * data.reward, data.terminated, value(data.next_obs), gamma)
    critic = c.switches.critic
    if critic == "nominal":
        backups = nominal
    else:

        def value_of(s_next: jax.Array, p: Any) -> jax.Array:
            return value(pad_observation(env.observation(s_next, p), ppo.input_size))

        strength = {"cvar": hp.cvar_alpha, "contamination": hp.contamination}.get(critic)
        backups = losses.robust_backups(
            env, data.state, data.env_action, ppo.sets[task].params, value_of, gamma,
            critic, strength, nominal, scale,
        )  # fmt: skip
    adv, target = losses.gae(backups, data.value, data.done, gamma, hp.gae_lambda)
    if not c.switches.epopt:
        return adv, target, jnp.ones_like(adv, bool)
    last = value(pad_observation(ts.obs, ppo.input_size)) / scale
    scores, closes = losses.episode_scores(data.reward, data.done, ts_before.running_return, last)
    return adv, target, losses.epopt_mask(scores, closes, hp.epopt_epsilon)


def chunk_metrics(c: ACConfig, state: ACState, per: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """A chunk's metrics (:data:`~robust_options.algorithm.METRICS`; per-task ones have a task
    axis) from its iterations' ``per`` (a leading iteration axis)."""
    bad = ~jnp.isfinite(per["loss"])
    first = state.iteration - c.chunk_iterations + 1
    steps = (first + jnp.arange(c.chunk_iterations)) * c.steps_per_iteration
    first_bad = jnp.min(jnp.where(bad, steps, jnp.iinfo(jnp.int32).max))
    return {
        "env_steps": jnp.full((len(state.tasks),), state.iteration * c.steps_per_iteration),
        "episodes": jnp.stack([ts.episodes for ts in state.tasks]),
        "episode_return": jnp.stack([acting.recent_mean(ts) for ts in state.tasks]),
        "loss": jnp.mean(per["loss"]),
        "updates": state.iteration * c.num_epochs * c.num_minibatches,
        "entropy": per["entropy"][-1],
        "value": jnp.mean(per["value"], axis=0),
        "nonfinite_loss": jnp.any(bad),
        "first_nonfinite_step": jnp.where(jnp.any(bad), first_bad, -1),
        "done": state.iteration >= c.num_iterations,
    }


def shuffled_minibatches(data: Any, key: jax.Array, num: int) -> Any:
    """``data`` (leaves ``(B, ...)``) permuted by ``key`` and cut into ``num`` minibatches."""
    rows = jax.tree.leaves(data)[0].shape[0]
    order = jax.random.permutation(key, rows)
    return jax.tree.map(lambda x: x[order].reshape(num, -1, *x.shape[1:]), data)


def make_ppo(config: ACConfig, sets: tuple[UncertaintySet, ...]) -> PPO:
    """The training functions of ``config``'s agent over each task's set ``sets``."""
    if len(sets) != len(config.tasks):
        raise ValueError(f"need one uncertainty set per task {config.tasks}, got {len(sets)}")
    return PPO(config, tuple(sets))
