"""DQN, Option-DQN and Robust-Option-DQN (RO-DQN): one code path, a few switches.

The paper's deep experiment (section "Non-linear ROPI: RO-DQN") trains one network on
two tasks, CartPole and Acrobot, acting in each task's nominal model. ``algo`` picks
the switches (:data:`ALGORITHMS`):

============  ============  ================  ===========================
algo          option heads  target            acting models
============  ============  ================  ===========================
dqn           no (1 head)   nominal           nominal (the misspecified agent)
odqn          yes           nominal           nominal
rodqn         yes           robust (min)      nominal (the paper's RO-DQN)
soft-robust   yes           mean over models  nominal
dr            yes           nominal           sampled from the uncertainty set
============  ============  ================  ===========================

Robust TD error (the paper's RO-DQN equation, after Shashua and Mannor 2017; eq. 1 for
the linear critic): for a replayed transition ``(s, a)`` of task ``k`` with uncertainty
set ``P_k``,

    y = min_{p in P_k} [ r_p + gamma (1 - terminated_p) max_a' Q_target(obs(s'_p), a') ],
    s'_p = transition(s, a, p),

computed by :func:`robust_options.robust.robust_target` (a ``vmap`` over the models, then
a ``min``, or a ``mean`` for soft-robust) inside the jitted update. The replay buffer
therefore stores the physical state ``s``. The nominal target is the usual
``r + gamma (1 - terminated) max_a' Q_target(obs(s'), a')`` of the stored transition.
Both bootstrap through truncation (a time limit) and never through termination.

Training acts in both tasks *at once*, ``num_envs`` environments per task (default one)
stepped in lockstep, rather than in alternating episodes as the paper does. Why: under
``jit``/``vmap`` an alternation is a ``lax.cond`` whose branches both run, so it would pay
for both tasks' steps and keep only one; in lockstep each update trains every head on a
batch of its own task's transitions (``batch_size / num_tasks`` each), so no head's Adam
moments go stale while the other task plays. The single-head DQN receives the same mixed
updates. The episode budget (the paper: 3000 episodes in total) is split equally: a task
stops acting after ``total_episodes / num_tasks`` episodes, and training stops when every
task has.

Beyond the paper, four static switches bring rejax's CartPole-v1 DQN config within reach
(``benchmarks/rejax_dqn.py``): ``num_envs`` parallel environments per task (one scan
step steps them all and stores each one's transition; step counts are env steps summed
over them), ``updates_per_step`` gradient updates whenever an update is due, ``double_dqn``
(the online network picks the bootstrap action, the target network values it, in the
nominal and in the robust target alike) and ``dueling`` heads (``networks.dueling_q``).
Their defaults (1, 1, off, off) give the paper's agent, bit for bit as before they existed.

The run is PureJaxRL-shaped: :meth:`DQN.init` builds a pytree of arrays,
:meth:`DQN.run_chunk` is a ``lax.scan`` over ``chunk_steps`` env steps, and :meth:`DQN.train`
is ``init`` plus every chunk; all three jit and vmap over seeds, and a run stopped between
chunks resumes exactly from its runner state.

Hyperparameters come in two kinds (rejax's split). *Static* fields of :class:`DQNConfig`
set array shapes, loop lengths or code paths (sizes, step counts, ``algo``, ``tasks``,
``num_models``, the four switches above) and are baked into the compiled function.
*Traced* ones (:data:`TRACED`: learning rate, Adam's epsilon, clipping threshold, gamma, Huber
threshold, Polyak rate, epsilon schedule) are float32 arrays in :class:`Hyperparams`,
carried in the runner state: ``jax.vmap(agent.train)(keys, hyperparams)`` runs many
configs x seeds in one compiled call, and a checkpoint holds its own hyperparameters.
With ``dataclasses.replace(agent, axis_name="runs")`` and ``jax.vmap(...,
axis_name="runs")`` the update's ``lax.cond`` stays a cond under the ``vmap``
(:meth:`DQN.shared`), as ``robust_options.search`` runs them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from robust_options import envs, replay
from robust_options.config import (
    is_int,
    is_real,
    require,
    require_positive_int,
    require_positive_real,
)
from robust_options.envs.uncertainty import UncertaintySet, paper_set
from robust_options.evaluate import Policy
from robust_options.networks import QNetwork, pad_observation
from robust_options.robust import robust_target


@dataclasses.dataclass(frozen=True)
class Switches:
    """What distinguishes the algorithms.

    Attributes:
      option_heads: one head per task (Option-DQN) instead of one shared head (DQN).
      target: ``"nominal"``, ``"min"`` (robust) or ``"mean"`` (soft-robust).
      randomise: act in a model drawn uniformly from the uncertainty set each episode
        (domain randomisation) instead of the nominal model.
    """

    option_heads: bool
    target: str
    randomise: bool


ALGORITHMS: dict[str, Switches] = {
    "dqn": Switches(option_heads=False, target="nominal", randomise=False),
    "odqn": Switches(option_heads=True, target="nominal", randomise=False),
    "rodqn": Switches(option_heads=True, target="min", randomise=False),
    "soft-robust": Switches(option_heads=True, target="mean", randomise=False),
    "dr": Switches(option_heads=True, target="nominal", randomise=True),
}


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of a run; validated on construction (errors name the field).

    Step counts are env steps per task, summed over the task's ``num_envs`` parallel
    environments (the tasks step in lockstep; one scan step is ``num_envs`` env steps per
    task); ``batch_size`` is the total over tasks per update.

    The fields in :data:`TRACED` reach the compiled run as arrays (:meth:`hyperparams`),
    so one compilation serves every value of them; the others are static.

    Defaults were chosen on the nominal two-task problem (3 seeds, 100k steps). The
    Huber threshold matters most: CartPole's Q-values approach ``1 / (1 - gamma) = 100``
    and its TD errors routinely exceed 1, so with ``huber_delta=1`` the loss is an L1
    loss for them, too weak to correct the max-operator's overestimation: mean Q grew
    past 400 (four times the bound) and the policy collapsed to ~10 steps. With 10 the
    loss is quadratic for typical errors and still caps outliers' gradients. Annealing
    the learning rate to 0 over ``max_steps`` steadies the end of a run: Option-DQN at
    150k steps, 3 seeds, greedy CartPole return 182.9 +- 24.1 with a constant rate and
    200.0 +- 0.0 annealed (Acrobot -76.9 +- 2.0 and -78.5 +- 1.9).
    """

    algo: str = "rodqn"
    tasks: tuple[str, ...] = ("CartPole", "Acrobot")
    # The paper's budget is 3000 episodes in total (``--total-episodes 3000``), but early
    # CartPole episodes last ~20 steps, so CartPole spends its 1500 after ~40k steps and
    # stops acting while Acrobot goes on: by default the budget is ``max_steps`` alone
    # (150k: Option-DQN solves both tasks).
    total_episodes: int | None = None  # episodes over all tasks, split equally; None: no cap
    max_steps: int = 150_000  # cap on env steps per task: the length of train()
    chunk_steps: int = 15_000  # env steps per task in one run_chunk
    num_models: int = 5  # sampled models per task's set (the paper: 5), plus the nominal
    uncertainty_seed: int = 0  # seed of the sampled uncertainty sets
    nominal_reward_termination: bool = False  # robust target with the observed r, done
    num_envs: int = 1  # parallel environments per task, stepped together
    hidden_size: int = 128
    dueling: bool = False  # dueling output layers: Q = V + A - mean(A)
    double_dqn: bool = False  # bootstrap Q_target(s', argmax_a' Q_online(s', a'))
    learning_rate: float = 2.5e-4
    anneal_lr: bool = True  # decay the learning rate linearly to 0 over max_steps
    adam_eps: float = 1e-8
    max_grad_norm: float = 10.0  # global-norm gradient clipping
    gamma: float = 0.99
    huber_delta: float = 10.0  # quadratic for |TD error| < 10 (see the class docstring)
    buffer_size: int = 50_000  # transitions stored per task
    batch_size: int = 64  # transitions per update, split equally between tasks
    learning_starts: int = 1_000  # env steps before the first update
    train_every: int = 1  # env steps between updates
    updates_per_step: int = 1  # gradient updates each time an update is due
    target_update_every: int = 1  # env steps between target-network updates
    target_tau: float = 0.005  # < 1: Polyak averaging; 1: copy the online network
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    exploration_steps: int = 20_000  # env steps of the linear epsilon decay
    return_window: int = 20  # episodes in the "recent return" metric

    def __post_init__(self) -> None:
        require(self.algo in ALGORITHMS, "algo", self.algo, f"one of {sorted(ALGORITHMS)}")
        tasks = self.tasks
        require(isinstance(tasks, tuple) and len(tasks) > 0, "tasks", tasks, "a non-empty tuple")
        for task in tasks:
            require(task in envs.REGISTRY, "tasks", task, f"one of {sorted(envs.REGISTRY)}")
        require(len(set(tasks)) == len(tasks), "tasks", tasks, "free of duplicates")
        n = len(tasks)
        if self.total_episodes is not None:
            require(
                is_int(self.total_episodes) and self.total_episodes >= n,
                "total_episodes",
                self.total_episodes,
                f"None or an integer >= the number of tasks ({n})",
            )
            require(
                self.total_episodes % n == 0,
                "total_episodes",
                self.total_episodes,
                f"divisible by the number of tasks ({n})",
            )
        require_positive_int(
            self, "max_steps", "chunk_steps", "num_models", "hidden_size", "buffer_size"
        )
        require_positive_int(self, "learning_starts", "train_every", "target_update_every")
        require_positive_int(self, "num_envs", "updates_per_step")
        for name in ("dueling", "double_dqn"):
            value = getattr(self, name)
            require(isinstance(value, bool), name, value, "a bool")
        require_positive_int(self, "exploration_steps", "return_window")
        require(
            self.max_steps % self.chunk_steps == 0,
            "max_steps",
            self.max_steps,
            f"a multiple of chunk_steps ({self.chunk_steps})",
        )
        require(
            self.chunk_steps % self.num_envs == 0,
            "chunk_steps",
            self.chunk_steps,
            f"a multiple of num_envs ({self.num_envs}): a scan step is num_envs env steps",
        )
        require(
            self.num_envs <= min(self.buffer_size, self.return_window),
            "num_envs",
            self.num_envs,
            f"at most buffer_size ({self.buffer_size}) and return_window "
            f"({self.return_window}): one step's transitions and finished episodes go to "
            "distinct rows",
        )
        require_positive_real(self, "learning_rate", "adam_eps", "max_grad_norm", "huber_delta")
        require(is_real(self.gamma) and 0 <= self.gamma <= 1, "gamma", self.gamma, "in [0, 1]")
        tau = self.target_tau
        require(is_real(tau) and 0 < tau <= 1, "target_tau", tau, "in (0, 1]")
        for name in ("epsilon_start", "epsilon_end"):
            value = getattr(self, name)
            require(is_real(value) and 0 <= value <= 1, name, value, "in [0, 1]")
        require_positive_int(self, "batch_size")
        require(self.batch_size % n == 0, "batch_size", self.batch_size, f"divisible by {n}")
        require(
            self.batch_size // n <= self.buffer_size,
            "batch_size",
            self.batch_size,
            f"at most num_tasks * buffer_size ({n * self.buffer_size}): a task's share of "
            "the batch must fit in its buffer",
        )

    @property
    def switches(self) -> Switches:
        """What ``algo`` switches on (heads, target, randomised acting)."""
        return ALGORITHMS[self.algo]

    @property
    def num_chunks(self) -> int:
        """Chunks in a run (``max_steps / chunk_steps``; a checkpoint after each)."""
        return self.max_steps // self.chunk_steps

    @property
    def scan_steps(self) -> int:
        """Scan steps in a chunk: each steps every task's ``num_envs`` environments once."""
        return self.chunk_steps // self.num_envs

    def uncertainty_sets(self) -> tuple[UncertaintySet, ...]:
        """The paper's uncertainty set of each task (5 sampled pole lengths / link masses)."""
        return tuple(paper_set(t, self.uncertainty_seed, self.num_models) for t in self.tasks)

    def hyperparams(self) -> Hyperparams:
        """The traced fields (:data:`TRACED`) as float32 scalars."""
        return Hyperparams(
            **{name: jnp.asarray(getattr(self, name), jnp.float32) for name in TRACED}
        )


# Fields that may differ between runs of one compiled function (see the module docstring).
TRACED: tuple[str, ...] = (
    "learning_rate",
    "adam_eps",
    "max_grad_norm",
    "gamma",
    "huber_delta",
    "target_tau",
    "epsilon_start",
    "epsilon_end",
    "exploration_steps",
)


@struct.dataclass
class Hyperparams:
    """The traced hyperparameters of one run (:data:`TRACED`), float32 arrays.

    Built by :meth:`DQNConfig.hyperparams`; stack several (:func:`stack_hyperparams`) to
    ``vmap`` training over configs. ``exploration_steps`` is a float here (exact for
    counts below 2**24).
    """

    learning_rate: jax.Array
    adam_eps: jax.Array
    max_grad_norm: jax.Array
    gamma: jax.Array
    huber_delta: jax.Array
    target_tau: jax.Array
    epsilon_start: jax.Array
    epsilon_end: jax.Array
    exploration_steps: jax.Array


def stack_hyperparams(configs: Sequence[DQNConfig]) -> Hyperparams:
    """The hyperparameters of ``configs`` stacked on a leading axis (for ``vmap``)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *(c.hyperparams() for c in configs))


@struct.dataclass
class Transition:
    """One step of one task as the replay buffer stores it.

    ``state`` is the *physical* state (``EnvState.physics``) so that the robust target
    can step it through every model; ``next_state`` is the observed outcome before any
    auto-reset; ``terminated`` excludes truncation (time limits bootstrap).
    """

    state: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    next_state: jax.Array


@struct.dataclass
class RunnerState:
    """Everything a run carries between steps and chunks: a pytree of arrays only.

    Per-task leaves have a leading task axis; per-environment leaves have a leading axis
    of ``num_tasks * num_envs`` rows, task-major (row ``k * num_envs + j`` is environment
    ``j`` of task ``k``), so one environment per task keeps the per-task layout. ``key`` is
    raw key data (uint32), so the state checkpoints like any array pytree.
    """

    params: Any
    target_params: Any
    opt_state: Any
    buffer: replay.ReplayBuffer
    env_state: envs.EnvState  # leaves (num_tasks * num_envs, ...)
    model: jax.Array  # (num_tasks * num_envs,) index of the model acted in (``dr``)
    episode_return: jax.Array  # (num_tasks * num_envs,) return of the episode in progress
    recent_returns: jax.Array  # (num_tasks, return_window) returns of the last episodes
    episodes: jax.Array  # (num_tasks,) finished episodes, over the task's environments
    env_steps: jax.Array  # (num_tasks,) env steps taken, over the task's environments
    step: jax.Array  # scan steps taken (x num_envs = env steps per task while it is active)
    updates: jax.Array  # gradient updates taken
    key: jax.Array
    hyperparams: Hyperparams  # the traced hyperparameters this run trains with


def _task(tree: Any, task: int) -> Any:
    """Task ``task``'s slice of a pytree with a leading task axis."""
    return jax.tree.map(lambda x: x[task], tree)


def _by_task(tree: Any, num_tasks: int) -> Any:
    """Leaves ``(num_tasks * n, ...)`` (task-major rows) as ``(num_tasks, n, ...)``."""
    return jax.tree.map(lambda x: x.reshape(num_tasks, -1, *x.shape[1:]), tree)


def _rows(tree: Any) -> Any:
    """The inverse of :func:`_by_task`: leaves ``(num_tasks, n, ...)`` as rows."""
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), tree)


def split_keys(key: jax.Array, n: int) -> jax.Array:
    """``n`` keys from ``key``, ``(n,)``: ``key`` itself when ``n == 1``.

    So one environment (or one update per step) draws exactly what it drew before
    ``num_envs`` and ``updates_per_step`` existed.
    """
    return key[None] if n == 1 else jax.random.split(key, n)


def crossed(steps: jax.Array, before: jax.Array, every: int) -> jax.Array:
    """Whether a multiple of ``every`` lies in ``(before, steps]``: an event is due.

    With one env step per scan step it is ``steps % every == 0``.
    """
    return steps // every > before // every


@dataclasses.dataclass(frozen=True)
class DQN:
    """The training functions of one config; build with :func:`make_train`.

    Attributes:
      config: the hyperparameters.
      envs: one environment per task.
      uncertainty: each task's uncertainty set; its ``nominal`` is the model trained in.
      network: the Q-network (one head, or one per task).
      axis_name: the name of the ``vmap`` axis over runs, if any (see :meth:`shared`).

    Methods that use a traced hyperparameter take ``hp`` (a :class:`Hyperparams`);
    ``None`` means the config's own (:meth:`DQNConfig.hyperparams`).
    """

    config: DQNConfig
    envs: tuple[envs.Environment, ...]
    uncertainty: tuple[UncertaintySet, ...]
    network: QNetwork
    axis_name: str | None = None

    def shared(self, pred: jax.Array) -> jax.Array:
        """``pred``, or under ``jax.vmap(..., axis_name=self.axis_name)`` whether any run has it.

        A ``lax.cond`` whose predicate is batched becomes a ``select`` that runs both
        branches and copies the whole state (replay buffer included) every step; with a
        predicate shared over the runs it stays a ``cond``, and each run masks its own
        outcome (:meth:`learn_if`).
        """
        return pred if self.axis_name is None else jax.lax.pmax(pred, self.axis_name)

    def hp(self, hp: Hyperparams | None) -> Hyperparams:
        """``hp``, or the config's hyperparameters when ``None``."""
        return self.config.hyperparams() if hp is None else hp

    def make_optimizer(self, hp: Hyperparams | None = None) -> optax.GradientTransformation:
        """Global-norm clipping, then Adam, at (traced) hyperparameters ``hp``.

        Built inside the traced function, so its constants may be tracers; the state's
        structure does not depend on ``hp``. The rate is annealed as :func:`learning_rate`.
        """
        hp = self.hp(hp)
        return optax.chain(
            optax.clip_by_global_norm(hp.max_grad_norm),
            optax.adam(learning_rate(self.config, hp.learning_rate), eps=hp.adam_eps),
        )

    @property
    def optimizer(self) -> optax.GradientTransformation:
        """:meth:`make_optimizer` at the config's hyperparameters."""
        return self.make_optimizer()

    # ---- static layout ----------------------------------------------------------------
    @property
    def num_tasks(self) -> int:
        """Tasks learnt in the one network."""
        return len(self.envs)

    @property
    def input_size(self) -> int:
        """Width of the shared input layout (the longest observation)."""
        return max(env.observation_size for env in self.envs)

    def head(self, task: int) -> int:
        """The head that acts and learns for ``task``: its own option, or the single head."""
        return task if self.config.switches.option_heads else 0

    def nominal(self, task: int) -> Any:
        """The params of ``task``'s nominal model (the one the agent acts in)."""
        return self.uncertainty[task].nominal

    def observe(self, task: int, s: jax.Array, params: Any) -> jax.Array:
        """Padded network input of physical state ``s`` (batched or not) of ``task``."""
        observation = self.envs[task].observation
        for _ in range(s.ndim - 1):
            observation = jax.vmap(observation, in_axes=(0, None))
        return pad_observation(observation(s, params), self.input_size)

    def q_values(self, params: Any, task: int, obs: jax.Array) -> jax.Array:
        """Q-values of padded observations ``obs`` from ``task``'s head."""
        return self.network.apply(params, obs, self.head(task))

    # ---- targets and loss -------------------------------------------------------------
    def next_value(
        self, target_params: Any, task: int, obs: jax.Array, online_params: Any = None
    ) -> jax.Array:
        """Bootstrap value ``V(s')`` of padded next observations ``obs``.

        ``max_a' Q_target(s', a')``; with ``double_dqn`` (van Hasselt et al. 2016)
        ``Q_target(s', argmax_a' Q_online(s', a'))``, which needs ``online_params``: the
        online network picks the action and the target network values it, so one network's
        overestimated action is not also the value bootstrapped from.
        """
        q = self.q_values(target_params, task, obs)
        if not self.config.double_dqn:
            return jnp.max(q, axis=-1)
        if online_params is None:
            raise ValueError("double_dqn targets need the online network's params")
        greedy = jnp.argmax(self.q_values(online_params, task, obs), axis=-1)
        return jnp.take_along_axis(q, greedy[..., None], axis=-1)[..., 0]

    def td_target(
        self,
        target_params: Any,
        task: int,
        batch: Transition,
        hp: Hyperparams | None = None,
        online_params: Any = None,
    ) -> jax.Array:
        """The TD target of each transition of ``batch`` (one task, leading batch axis).

        Nominal: ``r + gamma (1 - terminated) V(obs(s'))``. Robust / soft-robust: the
        paper's robust TD target, the ``min`` / ``mean`` over the task's uncertainty set of
        the same backup with ``s'_p = transition(s, a, p)`` and each model's own reward and
        termination (or the observed ones, with ``nominal_reward_termination``). ``V`` is
        :meth:`next_value` (``online_params`` only for ``double_dqn``), in every model.
        """
        gamma = self.hp(hp).gamma

        def next_value(s_next: jax.Array, params: Any) -> jax.Array:
            obs = self.observe(task, s_next, params)
            return self.next_value(target_params, task, obs, online_params)

        target = self.config.switches.target
        if target == "nominal":
            bootstrap = next_value(batch.next_state, self.nominal(task))
            alive = 1.0 - batch.terminated.astype(jnp.float32)
            return batch.reward + gamma * alive * bootstrap
        observed = (
            (batch.reward, batch.terminated) if self.config.nominal_reward_termination else None
        )

        def one(s: jax.Array, a: jax.Array, obs: Any) -> jax.Array:
            models = self.uncertainty[task].params
            return robust_target(self.envs[task], s, a, models, next_value, gamma, target, obs)

        return jax.vmap(one)(batch.state, batch.action, observed)

    def targets(
        self,
        target_params: Any,
        batch: Transition,
        hp: Hyperparams | None = None,
        online_params: Any = None,
    ) -> jax.Array:
        """:meth:`td_target` of every task, ``(num_tasks, B)``."""
        return jnp.stack(
            [
                self.td_target(target_params, k, _task(batch, k), hp, online_params)
                for k in range(self.num_tasks)
            ]
        )

    def task_loss(
        self,
        params: Any,
        task: int,
        batch: Transition,
        target: jax.Array,
        hp: Hyperparams | None = None,
    ) -> jax.Array:
        """Mean Huber TD loss of ``task``'s head on a batch of that task's transitions.

        ``Q(s, a)`` is read with a one-hot product rather than a gather, whose gradient
        (a scatter) costs more than the rest of the backward pass on CPU.
        """
        obs = self.observe(task, batch.state, self.nominal(task))
        q = self.q_values(params, task, obs)
        q_taken = jnp.sum(q * jax.nn.one_hot(batch.action, q.shape[-1], dtype=q.dtype), axis=-1)
        return optax.huber_loss(q_taken, target, delta=self.hp(hp).huber_delta).mean()

    def loss(
        self, params: Any, batch: Transition, targets: jax.Array, hp: Hyperparams | None = None
    ) -> jax.Array:
        """Sum over tasks of each task's loss; ``batch`` leaves are ``(num_tasks, B, ...)``."""
        return sum(
            self.task_loss(params, k, _task(batch, k), targets[k], hp)
            for k in range(self.num_tasks)
        )

    def update(
        self,
        params: Any,
        target_params: Any,
        opt_state: Any,
        batch: Transition,
        hp: Hyperparams | None = None,
    ) -> tuple[Any, Any, jax.Array]:
        """One gradient step: ``(params, opt_state, loss)``.

        The targets are computed first, outside the differentiated function: no gradient
        flows into them and autodiff never traces the (robust) target computation.
        """
        targets = self.targets(target_params, batch, hp, params)
        loss, grads = jax.value_and_grad(self.loss)(params, batch, targets, hp)
        updates, opt_state = self.make_optimizer(hp).update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    # ---- acting -----------------------------------------------------------------------
    def epsilon(self, step: jax.Array, hp: Hyperparams | None = None) -> jax.Array:
        """Linear decay from ``epsilon_start`` to ``epsilon_end`` over ``exploration_steps``."""
        hp = self.hp(hp)
        frac = jnp.clip(step / hp.exploration_steps, 0.0, 1.0)
        return hp.epsilon_start + frac * (hp.epsilon_end - hp.epsilon_start)

    def acting_params(self, task: int, model: jax.Array) -> tuple[Any, int | None]:
        """The models ``task``'s environments act in, and their ``vmap`` axis.

        ``model`` holds one index per environment. Nominal: the one unbatched nominal
        model (axis ``None``); ``dr``: model ``model[j]`` of the set for environment ``j``.
        """
        if not self.config.switches.randomise:
            return self.nominal(task), None
        return jax.tree.map(lambda x: x[model], self.uncertainty[task].params), 0

    def draw_models(self, key: jax.Array) -> jax.Array:
        """A uniformly drawn model index per environment, task-major (only ``dr`` uses it)."""
        n = self.config.num_envs
        draw = lambda size: jax.vmap(lambda k: jax.random.randint(k, (), 0, size))
        return jnp.concatenate(
            [
                draw(len(u))(split_keys(jax.random.fold_in(key, k), n))
                for k, u in enumerate(self.uncertainty)
            ]
        )

    def act(self, params: Any, task: int, obs: jax.Array, key: jax.Array, eps: jax.Array) -> Any:
        """Epsilon-greedy action of ``task``'s head for padded observation ``obs``."""
        explore_key, action_key = jax.random.split(key)
        greedy = jnp.argmax(self.q_values(params, task, obs))
        random = jax.random.randint(action_key, (), 0, self.network.num_actions)
        return jnp.where(jax.random.uniform(explore_key) < eps, random, greedy)

    def greedy_policy(self, runner_state: RunnerState, task: int) -> Policy:
        """``policy(key, obs) -> action``: greedy in ``task``'s head, for evaluation.

        ``obs`` is the task's own observation (unpadded), as ``evaluate_grid`` gives it.
        """
        params = runner_state.params

        def policy(key: jax.Array, obs: jax.Array) -> jax.Array:
            del key
            q = self.q_values(params, task, pad_observation(obs, self.input_size))
            return jnp.argmax(q, axis=-1)

        return policy

    # ---- the run ----------------------------------------------------------------------
    @property
    def episodes_per_task(self) -> int | None:
        """Each task's share of ``total_episodes``; ``None``: no episode cap."""
        total = self.config.total_episodes
        return None if total is None else total // self.num_tasks

    def active(self, runner: RunnerState) -> jax.Array:
        """Per task: still within its episode budget."""
        quota = self.episodes_per_task
        return jnp.ones_like(runner.episodes, bool) if quota is None else runner.episodes < quota

    def init(self, key: jax.Array, hyperparams: Hyperparams | None = None) -> RunnerState:
        """A fresh run: network, optimiser, empty buffers, and one reset per environment.

        ``hyperparams`` (default: the config's) are stored in the state, which every
        later step reads them from.
        """
        net_key, reset_key, model_key, run_key = jax.random.split(key, 4)
        dummy = jnp.zeros((self.input_size,), jnp.float32)
        params = self.network.init(net_key, dummy, method=QNetwork.all_heads)
        n = self.config.num_envs
        model = self.draw_models(model_key)
        states = []
        for k, env in enumerate(self.envs):
            models, axis = self.acting_params(k, model[k * n : (k + 1) * n])
            keys = split_keys(jax.random.fold_in(reset_key, k), n)
            states.append(jax.vmap(env.reset, in_axes=(0, axis))(keys, models)[1])
        env_state = _rows(jax.tree.map(lambda *xs: jnp.stack(xs), *states))
        s = env_state.physics[0]
        example = Transition(
            state=s, action=jnp.int32(0), reward=jnp.float32(0), terminated=False, next_state=s
        )
        zeros = jnp.zeros((self.num_tasks,), jnp.int32)
        return RunnerState(
            params=params,
            target_params=params,
            opt_state=self.make_optimizer().init(params),
            buffer=replay.init(example, self.num_tasks, self.config.buffer_size),
            env_state=env_state,
            model=model,
            episode_return=jnp.zeros((self.num_tasks * n,), jnp.float32),
            recent_returns=jnp.zeros((self.num_tasks, self.config.return_window), jnp.float32),
            episodes=zeros,
            env_steps=zeros,
            step=jnp.int32(0),
            updates=jnp.int32(0),
            key=jax.random.key_data(run_key),
            hyperparams=self.hp(hyperparams),
        )

    def env_step(
        self,
        task: int,
        q_params: Any,
        eps: jax.Array,
        state: envs.EnvState,
        params: Any,
        act_key: jax.Array,
        env_key: jax.Array,
    ) -> tuple[Transition, envs.EnvState, jax.Array, jax.Array]:
        """One epsilon-greedy step of one environment of ``task``: its transition, new
        state (auto-reset), reward and done."""
        obs = self.observe(task, state.physics, params)
        action = self.act(q_params, task, obs, act_key, eps)
        _, new_state, reward, done, info = self.envs[task].step(env_key, state, action, params)
        item = Transition(
            state=state.physics,
            action=action.astype(jnp.int32),
            reward=reward,
            terminated=info["terminated"],
            next_state=info["final_state"].physics,
        )
        return item, new_state, reward, done

    def collect(self, runner: RunnerState, key: jax.Array, active: jax.Array) -> RunnerState:
        """One epsilon-greedy env step in every environment of every active task.

        Stores every environment's transition; env steps and episodes count over the
        environments. Episodes finished in the same step enter the recent-return window
        in environment order.
        """
        act_key, env_key, model_key = jax.random.split(key, 3)
        c, tasks = self.config, jnp.arange(self.num_tasks)
        eps = self.epsilon(runner.step * c.num_envs, runner.hyperparams)
        env_state = _by_task(runner.env_state, self.num_tasks)
        model = _by_task(runner.model, self.num_tasks)
        outcomes = []
        for k in range(self.num_tasks):
            models, axis = self.acting_params(k, model[k])
            keys = [split_keys(jax.random.fold_in(x, k), c.num_envs) for x in (act_key, env_key)]
            step = jax.vmap(self.env_step, in_axes=(None, None, None, 0, axis, 0, 0))
            outcomes.append(step(k, runner.params, eps, _task(env_state, k), models, *keys))
        items, new_state, reward, done = jax.tree.map(lambda *x: jnp.stack(x), *outcomes)
        finished = done & active[:, None]  # (num_tasks, num_envs)
        before = _by_task(runner.episode_return, self.num_tasks)
        ret = before + reward
        nth = runner.episodes[:, None] + jnp.cumsum(finished, axis=1) - 1
        slot = jnp.where(finished, nth % c.return_window, c.return_window)  # else dropped
        running = jnp.where(active[:, None], ret, before)
        row_active = jnp.repeat(active, c.num_envs)
        keep = lambda new, old: jax.tree.map(
            lambda n, o: jnp.where(
                row_active.reshape(row_active.shape + (1,) * (n.ndim - 1)), n, o
            ),
            new,
            old,
        )
        return runner.replace(
            buffer=replay.extend(runner.buffer, items, active),
            env_state=keep(_rows(new_state), runner.env_state),
            model=jnp.where(_rows(finished), self.draw_models(model_key), runner.model),
            episode_return=_rows(jnp.where(finished, 0.0, running)),
            recent_returns=runner.recent_returns.at[tasks[:, None], slot].set(ret, mode="drop"),
            episodes=runner.episodes + jnp.sum(finished, axis=1),
            env_steps=runner.env_steps + active * c.num_envs,
        )

    def learn(self, runner: RunnerState, key: jax.Array) -> tuple[RunnerState, jax.Array]:
        """``updates_per_step`` updates, each on a fresh batch (each task's share from its
        own buffer), against the same target network; their mean loss."""

        def one(runner: RunnerState, key: jax.Array) -> tuple[RunnerState, jax.Array]:
            batch = replay.sample(runner.buffer, key, self.config.batch_size // self.num_tasks)
            params, opt_state, loss = self.update(
                runner.params, runner.target_params, runner.opt_state, batch, runner.hyperparams
            )
            return runner.replace(
                params=params, opt_state=opt_state, updates=runner.updates + 1
            ), loss

        runner, losses = jax.lax.scan(one, runner, split_keys(key, self.config.updates_per_step))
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
        and one not, copies them every step (2.5x slower with an episode budget, measured
        in BENCHMARKS.md); the runner stops after the chunk in which every seed is done.
        """
        c = self.config
        active = self.active(runner)
        alive = jnp.any(active)
        key, collect_key, sample_key = jax.random.split(jax.random.wrap_key_data(runner.key), 3)
        t = runner.step + 1
        steps, before = t * c.num_envs, runner.step * c.num_envs  # env steps per task
        runner = self.collect(runner, collect_key, active)
        learning = alive & (steps >= c.learning_starts)
        updated = learning & crossed(steps, before, c.train_every)
        runner, loss = self.learn_if(runner, sample_key, updated)
        refresh = learning & crossed(steps, before, c.target_update_every)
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
        """``chunk_steps`` env steps per task; metrics of the chunk (per-task entries have a
        task axis).

        Metrics: ``env_steps`` and ``episodes`` (cumulative, per task), ``recent_return``
        (mean of the last ``return_window`` episodes per task; NaN before the first),
        ``loss`` (mean over the chunk's updates; NaN if none), ``updates``, ``epsilon``,
        ``nonfinite_loss`` (an update's loss was NaN or inf), ``first_nonfinite_step``
        (its env step per task, -1 if none) and ``done`` (every task has spent its budget).
        """
        n, start = self.config.num_envs, runner.step
        runner, (losses, updated) = jax.lax.scan(
            lambda r, _: self.step(r), runner, None, self.config.scan_steps
        )
        bad = updated & ~jnp.isfinite(losses)
        steps = (start + 1 + jnp.arange(self.config.scan_steps)) * n
        filled = jnp.minimum(runner.episodes, self.config.return_window)
        window = jnp.arange(self.config.return_window)[None, :] < filled[:, None]
        recent = jnp.sum(jnp.where(window, runner.recent_returns, 0.0), axis=1) / filled
        num_updates = jnp.sum(updated)
        t_max = jnp.iinfo(jnp.int32).max
        metrics = {
            "env_steps": runner.env_steps,
            "episodes": runner.episodes,
            "recent_return": jnp.where(filled > 0, recent, jnp.nan),
            "loss": jnp.where(
                num_updates > 0, jnp.sum(jnp.where(updated, losses, 0.0)) / num_updates, jnp.nan
            ),
            "updates": runner.updates,
            "epsilon": self.epsilon(runner.step * n, runner.hyperparams),
            "nonfinite_loss": jnp.any(bad),
            "first_nonfinite_step": jnp.where(
                jnp.any(bad), jnp.min(jnp.where(bad, steps, t_max)), -1
            ),
            "done": ~jnp.any(self.active(runner)),
        }
        return runner, metrics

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


def learning_rate(
    config: DQNConfig, rate: float | jax.Array | None = None
) -> float | jax.Array | optax.Schedule:
    """The constant rate, or (``anneal_lr``) a linear decay to 0 at the run's last update.

    ``rate`` (default ``config.learning_rate``) may be traced; the decay's length is set
    by static fields only: the scan steps from the first that learns to the last, times
    the updates each makes (every scan step updates once ``train_every <= num_envs``).
    """
    rate = config.learning_rate if rate is None else rate
    if not config.anneal_lr:
        return rate
    n = config.num_envs
    first = -(-config.learning_starts // n)  # the first scan step that learns (a ceiling)
    due = (config.max_steps // n - first + 1) * n // max(config.train_every, n)
    return optax.linear_schedule(rate, 0.0, max(1, due * config.updates_per_step))


def make_train(config: DQNConfig, uncertainty_sets: Sequence[UncertaintySet] | None = None) -> DQN:
    """The training functions of ``config``.

    Args:
      config: the hyperparameters.
      uncertainty_sets: one per task, in ``config.tasks`` order; default
        ``config.uncertainty_sets()``. Each set's ``nominal`` is the model the agent
        trains in, so a set built on a custom nominal (say, a shorter time limit) changes
        the training environment too.
    """
    sets = config.uncertainty_sets() if uncertainty_sets is None else tuple(uncertainty_sets)
    task_envs = tuple(envs.make(t) for t in config.tasks)
    require(len(sets) == len(task_envs), "uncertainty_sets", sets, "one set per task")
    for env, u in zip(task_envs, sets, strict=True):
        require(
            isinstance(u.nominal, env.params_type),
            "uncertainty_sets",
            u,
            f"a set of {env.params_type.__name__} for task {env.name}",
        )
    actions = {env.num_actions(u.nominal) for env, u in zip(task_envs, sets, strict=True)}
    require(len(actions) == 1, "tasks", config.tasks, "tasks with equal numbers of actions")
    switches = config.switches
    network = QNetwork(
        num_actions=actions.pop(),
        num_heads=len(task_envs) if switches.option_heads else 1,
        hidden_size=config.hidden_size,
        dueling=config.dueling,
    )
    return DQN(config, task_envs, sets, network)
