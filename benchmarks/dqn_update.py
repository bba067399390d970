"""Cost of one jitted DQN update: bare flax + optax references, DQN, Option-DQN, RO-DQN.

The update is :func:`robust_options.qlearning.update.update`, the function training runs:
the Huber TD loss of every task's head, its gradient, global-norm clipping and Adam. The
references are the same update written bare with flax and optax (:func:`bare_update`):
the target network's forward pass on the next observations, the Huber loss, clipping and
Adam, on the same batch size, for the paper's 3 x 128 ReLU network with one head
(``bare``, the network of the single-head ``dqn``) and with the last hidden and output
layers duplicated (``bare-2-heads``, Option-DQN's network). The batch is ``--batch``
transitions in total (half CartPole, half Acrobot, physical states drawn from each
task's reset distribution widened by 20x, random actions). RO-DQN's target steps every
transition through each model of its task's uncertainty set (the nominal model and
``--num-models`` samples: 6 models by default) and evaluates the target network on every
outcome.

Each timing is a jitted ``lax.fori_loop`` of ``--inner`` updates (the training loop's
pattern: no per-update dispatch) cycling through 16 distinct batches, repeated
``--repeats`` times with the variants interleaved (so load from other processes hits
all); the median and minimum per update and the median ratio of the interleaved pairs
are reported. Compilation is excluded.

    python benchmarks/dqn_update.py
    python benchmarks/dqn_update.py --batch 128 --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from robust_options import qlearning
from robust_options.qlearning.replay import ToldTransition
from robust_options.qlearning.update import update as deep_update

ALGOS = ("bare", "bare-2-heads", "dqn", "odqn", "rodqn")
# ``odqn-alternate``: Option-DQN's update under the alternating schedule (one task's loss,
# the other head and its Adam moments kept).
ROBUST_VARIANTS = ("rodqn-cvar", "rodqn-eps", "rodqn-double", "static-robust", "odqn-alternate")
# ``-box``: trained against a box over the paper's range of each task's field (a continuous
# set): RO-DQN's min searched by projected gradient, the episode-static agent's omega drawn
# from the box. The search costs (vertices + centre + box_samples) x (box_steps + 1)
# gradient passes through the dynamics and the target network. The
# universal reference's update is the episode-static one's (it differs in how it acts).
BOX_VARIANTS = ("rodqn-box", "static-robust-box", "universal-box")
BOXES = ("CartPole:length=0.5~5.0", "Acrobot:link_mass_1=1.0~5.0")
BANK = 16  # distinct batches cycled through, so no update is loop-invariant


def random_batch(agent: qlearning.Agent, key: jax.Array, per_task: int) -> qlearning.Transition:
    """Plausible transitions of every task, stacked on a leading task axis."""
    items = []
    for k, env in enumerate(agent.envs):
        nominal = agent.nominal(k)
        keys = jax.random.split(jax.random.fold_in(key, k), per_task)
        s = jax.vmap(lambda kk, p=nominal, e=env: 20.0 * e.sample_initial(kk, p))(keys)
        a = jax.random.randint(jax.random.fold_in(key, 100 + k), (per_task,), 0, 2)
        s_next = jax.vmap(lambda s, a, p=nominal, e=env: e.transition(s, a, p))(s, a)
        terminated = jax.vmap(lambda x, p=nominal, e=env: e.is_terminal(x, p))(s_next)
        reward = jax.vmap(lambda x, d, p=nominal, e=env: e.reward(x, d, p))(s_next, terminated)
        item = qlearning.Transition(s, a, reward, terminated, s_next)
        if agent.config.switches.privileged:  # told the (drawn) model each was acted in
            omega = jax.random.uniform(
                jax.random.fold_in(key, 200 + k), (per_task, agent.omega_size)
            )
            item = ToldTransition(**vars(item), omega=omega)
        items.append(item)
    return jax.tree.map(lambda *xs: jnp.stack(xs), *items)


class BareQ(nn.Module):
    """The paper's network: 3 hidden layers of 128 ReLU units; with ``heads=2`` the last
    hidden layer and the output layer are duplicated, the first half of the batch going
    through head 0 and the second through head 1 (Option-DQN's network, written plainly).
    """

    heads: int = 1
    num_actions: int = 2

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for _ in range(2):
            x = nn.relu(nn.Dense(128)(x))
        parts = jnp.split(x, self.heads)
        head = lambda x: nn.Dense(self.num_actions)(nn.relu(nn.Dense(128)(x)))
        return jnp.concatenate([head(part) for part in parts])


def bare_update(batch_size: int, inner: int, heads: int) -> Callable[[], float]:
    """The reference: a plain DQN update of :class:`BareQ` on ``batch_size`` transitions."""
    net = BareQ(heads)
    tx = optax.chain(optax.clip_by_global_norm(10.0), optax.adam(2.5e-4))
    keys = jax.random.split(jax.random.key(1), 4)
    obs = jax.random.normal(keys[0], (BANK, batch_size, 6))
    next_obs = jax.random.normal(keys[1], (BANK, batch_size, 6))
    actions = jax.random.randint(keys[2], (BANK, batch_size), 0, 2)
    rewards = jax.random.normal(keys[3], (BANK, batch_size))
    params = net.init(jax.random.key(0), obs[0])
    target_params, opt_state = params, tx.init(params)

    def update(params, opt_state, i):
        q_next = net.apply(target_params, next_obs[i % BANK])
        target = rewards[i % BANK] + 0.99 * jnp.max(q_next, axis=-1)

        def loss_fn(p):
            q = net.apply(p, obs[i % BANK])
            q_taken = jnp.take_along_axis(q, actions[i % BANK][:, None], axis=-1)[:, 0]
            return optax.huber_loss(q_taken, target, delta=10.0).mean()

        loss, grads = jax.value_and_grad(loss_fn)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return timed(update, params, opt_state, inner)


def timed(update: Callable, params, opt_state, inner: int) -> Callable[[], float]:
    """``run() -> seconds per update`` of ``inner`` updates in one jitted ``fori_loop``."""

    @jax.jit
    def many(params, opt_state):
        def body(i, carry):
            params, opt_state, total = carry
            params, opt_state, loss = update(params, opt_state, i)
            return params, opt_state, total + loss

        return jax.lax.fori_loop(0, inner, body, (params, opt_state, jnp.float32(0)))

    def run() -> float:
        start = time.perf_counter()
        jax.block_until_ready(many(params, opt_state))
        return (time.perf_counter() - start) / inner

    run()  # compile and warm up
    return run


def compiled_updates(
    algo: str, batch_size: int, inner: int, num_models: int
) -> Callable[[], float]:
    """A function that runs ``inner`` updates of ``algo`` and returns seconds per update."""
    alternate, boxed = algo.endswith("-alternate"), algo.endswith("-box")
    config = qlearning.DQNConfig(
        algo=algo.removesuffix("-alternate").removesuffix("-box"),
        batch_size=batch_size,
        num_models=num_models,
        schedule="alternate" if alternate else "lockstep",
        uncertainty=BOXES if boxed else (),
    )
    dqn = qlearning.make_dqn(config, config.uncertainty_sets())
    agent = dqn.agent
    training = jnp.arange(agent.num_tasks) == 0 if alternate else None
    runner = dqn.init(jax.random.key(0))
    keys = jax.random.split(jax.random.key(1), BANK)
    bank = jax.vmap(lambda k: random_batch(agent, k, batch_size // agent.num_tasks))(keys)
    hp, target_params = runner.hyperparams, runner.target_params

    def update(params, opt_state, i):
        batch = jax.tree.map(lambda x: x[i % BANK], bank)
        key = jax.random.fold_in(jax.random.key(2), i)  # the per-model target's draws
        return deep_update(agent, params, target_params, opt_state, batch, hp, key, training)

    return timed(update, runner.params, runner.opt_state, inner)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64, help="transitions per update, total")
    parser.add_argument("--inner", type=int, default=200, help="updates per timed call")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--smoke", action="store_true", help="a few updates, to check it runs")
    parser.add_argument(
        "--variants",
        action="store_true",
        help="also the softer robust targets, static-robust, the box-trained agents",
    )
    parser.add_argument(
        "--num-models", type=int, default=5, help="sampled models per set (+ the nominal)"
    )
    args = parser.parse_args()
    if args.smoke:
        args.inner, args.repeats = 5, 1
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}; batch {args.batch}; "
        f"{args.num_models + 1} models per set"
    )
    runs = {"bare": bare_update(args.batch, args.inner, 1)}
    runs["bare-2-heads"] = bare_update(args.batch, args.inner, 2)
    algos = ALGOS + (ROBUST_VARIANTS + BOX_VARIANTS if args.variants else ())
    for algo in algos[2:]:
        runs[algo] = compiled_updates(algo, args.batch, args.inner, args.num_models)
    times: dict[str, list[float]] = {algo: [] for algo in runs}
    for _ in range(args.repeats):  # interleaved, so load from other processes hits both
        for algo, run in runs.items():
            times[algo].append(run())
    for algo, ts in times.items():
        print(
            f"{algo:>6}: median {statistics.median(ts) * 1e6:7.1f} us, min {min(ts) * 1e6:7.1f} us"
        )
    ratios = (
        ("dqn", "bare"),  # one head: the framework's own overhead
        ("odqn", "bare-2-heads"),  # the same network written bare
        ("odqn", "bare"),  # a second head's parameters cost memory traffic
        ("rodqn", "odqn"),
        *((v, "odqn") for v in ROBUST_VARIANTS + BOX_VARIANTS if v in times),
    )
    for num, den in ratios:
        pairs = zip(times[num], times[den], strict=True)
        ratio = statistics.median(a / b for a, b in pairs)
        print(f"{num:>5} / {den:<12} (median of pairs): {ratio:.2f}")


if __name__ == "__main__":
    main()
