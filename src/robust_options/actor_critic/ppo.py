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
from robust_options.nature import Nature, recent_mean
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
    def natures(self) -> tuple[Nature, ...]:
        """Each task's nature: the models its environments act in."""
        kind = self.config.switches.nature
        return tuple(Nature.of(kind, u, self.config.num_envs) for u in self.sets)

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
                self.config, env, task_nature, self.input_size, jax.random.fold_in(task_key, k), hp
            )
            for k, (env, task_nature) in enumerate(zip(self.envs, self.natures, strict=True))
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

    def iteration(self, state: ACState, _: Any = None) -> tuple[ACState, dict[str, jax.Array]]:
        """One PPO iteration: rollouts, targets, the update, the normalisers."""
        hp = state.hyperparams
        key, update_key, *task_keys = jax.random.split(
            jax.random.wrap_key_data(state.key), 2 + len(self.sets)
        )
        before, batches, tasks = state.tasks, [], []
        for k, ts in enumerate(before):
            new, data = rollout(self, state.params, k, ts, task_keys[k], hp)
            adv, target, mask = targets(self, state.params, k, data, ts, new, hp)
            batches.append((data, adv, target, mask))
            tasks.append(new)
        norms = tuple(ts.normalizer for ts in before)
        state, loss, info = update(self, state, tuple(batches), norms, update_key)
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
        """``chunk_iterations`` iterations, those past the run's masked (a shorter last
        chunk); the chunk's metrics (:func:`chunk_metrics`)."""

        def one(state: ACState, _: Any) -> tuple[ACState, dict[str, jax.Array]]:
            valid = state.iteration < self.config.num_iterations
            new, per = self.iteration(state)
            kept = jax.tree.map(lambda n, o: jnp.where(valid, n, o), new, state)
            return kept, {**per, "valid": valid}

        state, per = jax.lax.scan(one, state, None, self.config.chunk_iterations)
        return state, chunk_metrics(self.config, state, per)

    # ---- the learned policy ------------------------------------------------------------------
    def greedy_policy(self, state: ACState, task: int) -> Policy:
        """The most likely action, or the mean (clipped)."""
        spec, norm = self.specs[task], state.tasks[task].normalizer

        def policy(key: jax.Array, obs: jax.Array) -> jax.Array:
            del key
            out = self.network.apply(
                state.params,
                self.inputs(pad_observation(obs, self.input_size), norm),
                task,
                method="policy",
            )
            return nets.mode(out, spec)

        return memoryless(policy)


def rollout(
    ppo: PPO, params: Any, task: int, ts: TaskState, key: jax.Array, hp: Hyperparams
) -> tuple[TaskState, Rollout]:
    """``num_steps`` steps of task ``task``'s environments."""
    env, spec, task_nature = ppo.envs[task], ppo.specs[task], ppo.natures[task]
    log_std = params["params"][f"log_std_{task}"]
    norm = ts.normalizer

    def step(ts: TaskState, key: jax.Array) -> tuple[TaskState, Rollout]:
        act_key, env_key = jax.random.split(key)
        obs = pad_observation(ts.obs, ppo.input_size)
        out, value = ppo.network.apply(params, ppo.inputs(obs, norm), task)
        keys = jax.random.split(act_key, ppo.config.num_envs)
        action = jax.vmap(lambda k, o: nets.sample(k, o, log_std, spec))(keys, out)
        env_a = nets.env_action(action, spec)
        s = ts.env_state.physics
        ts, (next_obs, reward, terminated, done) = acting.step(
            ppo.config, env, task_nature, ts, env_a, env_key, hp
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
            next_obs=pad_observation(next_obs, ppo.input_size),
        )
        return ts, row

    return jax.lax.scan(step, ts, jax.random.split(key, ppo.config.num_steps))


def ppo_losses(
    ppo: PPO, params: Any, batches: tuple, norms: tuple, hp: Hyperparams
) -> tuple[jax.Array, dict]:
    """The sum over tasks of each task's PPO loss on its minibatch."""
    total, stats = 0.0, []
    for task, ((data, adv, target, mask), norm) in enumerate(zip(batches, norms, strict=True)):
        spec, log_std = ppo.specs[task], params["params"][f"log_std_{task}"]
        out, value = ppo.network.apply(params, ppo.inputs(data.obs, norm), task)
        loss, info = losses.ppo_loss(
            nets.log_prob(out, log_std, data.action, spec),
            data.logp,
            adv,
            value,
            data.value,
            target,
            nets.entropy(out, log_std, spec),
            mask,
            hp.clip_eps,
            hp.vf_coef,
            hp.ent_coef,
        )
        total, stats = total + loss, [*stats, info]
    return total, jax.tree.map(lambda *x: jnp.stack(x), *stats)


def update(
    ppo: PPO, state: ACState, batches: tuple, norms: tuple, key: jax.Array
) -> tuple[ACState, jax.Array, dict]:
    """``num_epochs`` epochs over every task's iteration, in minibatches."""
    c, hp = ppo.config, state.hyperparams
    tx = ppo.optimizer(hp)
    flat = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), batches)

    def epoch(carry, key):
        shuffled = tuple(
            shuffled_minibatches(b, jax.random.fold_in(key, k), c.num_minibatches)
            for k, b in enumerate(flat)
        )

        def minibatch(carry, mb):
            params, opt_state = carry
            grad_fn = jax.value_and_grad(ppo_losses, argnums=1, has_aux=True)
            (loss, info), grads = grad_fn(ppo, params, mb, norms, hp)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), (loss, info)

        return jax.lax.scan(minibatch, carry, shuffled)

    (params, opt_state), (loss, info) = jax.lax.scan(
        epoch, (state.params, state.opt_state), jax.random.split(key, c.num_epochs)
    )
    return state.replace(params=params, opt_state=opt_state), loss, info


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
            env,
            data.state,
            data.env_action,
            ppo.sets[task].params,
            value_of,
            gamma,
            critic,
            strength,
            nominal,
            scale,
        )
    adv, target = losses.gae(backups, data.value, data.done, gamma, hp.gae_lambda)
    if not c.switches.epopt:
        return adv, target, jnp.ones_like(adv, bool)
    last = value(pad_observation(ts.obs, ppo.input_size)) / scale
    scores, closes = losses.episode_scores(data.reward, data.done, ts_before.running_return, last)
    return adv, target, losses.epopt_mask(scores, closes, hp.epopt_epsilon)


def chunk_metrics(c: ACConfig, state: ACState, per: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """A chunk's metrics (:data:`~robust_options.algorithm.METRICS`; per-task ones have a task
    axis) from its iterations' ``per`` (a leading iteration axis; ``valid`` marks those
    within the run)."""
    valid = per["valid"]
    count = jnp.maximum(jnp.sum(valid), 1)
    mean = lambda x: jnp.sum(jnp.where(valid.reshape(-1, *(1,) * (x.ndim - 1)), x, 0), 0) / count
    bad = valid & ~jnp.isfinite(per["loss"])
    first = state.iteration - jnp.sum(valid) + 1
    steps = (first + jnp.arange(c.chunk_iterations)) * c.steps_per_iteration
    first_bad = jnp.min(jnp.where(bad, steps, jnp.iinfo(jnp.int32).max))
    return {
        "env_steps": jnp.full((len(state.tasks),), state.iteration * c.steps_per_iteration),
        "episodes": jnp.stack([ts.episodes for ts in state.tasks]),
        "episode_return": jnp.stack(
            [recent_mean(t.recent_returns, t.episodes) for t in state.tasks]
        ),
        "loss": mean(per["loss"]),
        "updates": state.iteration * c.num_epochs * c.num_minibatches,
        "entropy": mean(per["entropy"]),
        "value": mean(per["value"]),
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
