"""The actor-critic family (deep ROPI): its losses against hand computation, the robust
critic against brute-force stepping of each model, EPOpt, and the Trainer contract."""

from __future__ import annotations

import csv
import math
import shutil

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import eval_sweep
import train
from robust_options import algorithms, envs, nature
from robust_options.actor_critic import ACConfig, losses, make_ppo
from robust_options.actor_critic import network as nets
from robust_options.actor_critic.ppo import targets as ppo_targets
from robust_options.config import hyperparams_of
from robust_options.envs import sets


def hand_gae(deltas, done, gamma, lam):
    adv, nxt = np.zeros_like(deltas), 0.0
    for t in reversed(range(len(deltas))):
        nxt = deltas[t] + gamma * lam * (1 - done[t]) * nxt
        adv[t] = nxt
    return adv


def test_gae_matches_a_hand_computation_and_stops_at_episode_ends():
    backups = np.array([1.0, 2.0, 0.5, -1.0], np.float32)
    values = np.array([0.2, 0.4, -0.3, 0.1], np.float32)
    done = np.array([False, True, False, False])
    adv, target = losses.gae(backups, values, done, jnp.float32(0.9), jnp.float32(0.8))
    expected = hand_gae(backups - values, done, 0.9, 0.8)
    np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(target, expected + values, rtol=1e-5, atol=1e-7)
    # step 1 ends an episode: its advantage is its own delta, nothing of step 2 leaks back
    np.testing.assert_allclose(adv[1], backups[1] - values[1], rtol=1e-6)


def test_the_clipped_loss_matches_a_hand_computation():
    rng = np.random.default_rng(0)
    logp, old_logp = rng.normal(size=6) * 0.3, rng.normal(size=6) * 0.3
    adv, values, old_values, targets = (rng.normal(size=6) for _ in range(4))
    ent = rng.uniform(size=6)
    mask = np.array([True, True, False, True, True, False])
    clip, vf, ec = 0.2, 0.5, 0.01
    arrays = (logp, old_logp, adv, values, old_values, targets, ent)
    loss, info = losses.ppo_loss(
        *(jnp.asarray(x, jnp.float32) for x in arrays), jnp.asarray(mask), clip, vf, ec
    )
    a = (adv[mask] - adv[mask].mean()) / (adv[mask].std() + 1e-8)
    ratio = np.exp(logp[mask] - old_logp[mask])
    policy = -np.mean(np.minimum(ratio * a, np.clip(ratio, 1 - clip, 1 + clip) * a))
    clipped = old_values + np.clip(values - old_values, -clip, clip)
    value = 0.5 * np.mean(np.maximum((values - targets) ** 2, (clipped - targets) ** 2))
    np.testing.assert_allclose(info["policy_loss"], policy, rtol=1e-5)
    np.testing.assert_allclose(info["value_loss"], value, rtol=1e-5)
    np.testing.assert_allclose(loss, policy + vf * value - ec * ent[mask].mean(), rtol=1e-5)


def test_log_probabilities_and_entropies_match_closed_forms():
    logits = jnp.array([[0.3, -1.2, 2.0], [0.0, 0.0, 0.0]])
    spec = nets.ActionSpec(False, 3)
    p = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    np.testing.assert_allclose(nets.log_prob(logits, None, jnp.array([2, 1]), spec),
                               np.log([p[0, 2], p[1, 1]]), rtol=1e-6)  # fmt: skip
    np.testing.assert_allclose(
        nets.entropy(logits, None, spec), -(p * np.log(p)).sum(-1), rtol=1e-6
    )
    gauss = nets.ActionSpec(True, 2, high=2.0)
    mean, log_std = jnp.array([[0.5, -1.0]]), jnp.array([-0.3, 0.4])
    action = jnp.array([[1.5, 0.2]])
    density = stats.norm(np.asarray(mean), np.exp(np.asarray(log_std)))
    np.testing.assert_allclose(nets.log_prob(mean, log_std, action, gauss),
                               density.logpdf(np.asarray(action)).sum(-1), rtol=1e-5)  # fmt: skip
    np.testing.assert_allclose(
        nets.entropy(mean, log_std, gauss), density.entropy().sum(-1), rtol=1e-5
    )
    assert nets.mode(jnp.array([[3.0, -0.5]]), gauss).tolist() == [[2.0, -0.5]]  # clipped


def _value(s_next, params):
    """A fixed critic of the next physical state (its observation), for brute-force checks."""
    obs = envs.cartpole.observation(s_next, params)
    return jnp.sum(obs * jnp.array([0.5, -1.0, 3.0, 0.2])) + params.length


CARTPOLE = envs.make("CartPole")


def _transitions(n=16, seed=0):
    key_s, key_a = jax.random.split(jax.random.key(seed))
    s = jax.random.uniform(key_s, (n, 4), minval=-0.25, maxval=0.25)
    s = s.at[0].set(jnp.array([0.0, 0.0, 0.21, 1.0]))  # past the threshold: a termination
    return s, jax.random.randint(key_a, (n,), 0, 2)


def _brute_force(s, a, models, gamma):
    """Every model stepped by hand: ``(n, K)`` backups."""
    out = []
    for p in models:
        row = []
        for si, ai in zip(s, a, strict=True):
            nxt = envs.cartpole.transition(si, ai, p)
            term = envs.cartpole.is_terminal(nxt, p)
            row.append(1.0 + gamma * (1.0 - float(term)) * float(_value(nxt, p)))
        out.append(row)
    return np.array(out).T


def test_the_robust_critic_at_one_model_is_the_nominal_backup():
    s, a = _transitions()
    nominal = CARTPOLE.default_params
    models = sets.from_values(nominal, length=[0.5]).params
    gamma = jnp.float32(0.99)
    y = losses.robust_backups(CARTPOLE, s, a, models, _value, gamma, "min", None,
                              jnp.zeros(len(a)), jnp.float32(1.0))  # fmt: skip
    expected = _brute_force(s, a, [nominal], 0.99)[:, 0]
    np.testing.assert_allclose(y, expected, rtol=1e-5)
    assert envs.cartpole.is_terminal(envs.cartpole.transition(s[0], a[0], nominal), nominal)


@pytest.mark.parametrize(
    "reduction, strength", [("min", None), ("cvar", 1.0), ("cvar", 0.5), ("contamination", 0.3)]
)
def test_the_robust_critic_at_two_models_is_the_brute_force_reduction(reduction, strength):
    s, a = _transitions(seed=1)
    lengths = [0.5, 3.0]
    ms = sets.from_values(CARTPOLE.default_params, length=lengths)
    per_model = _brute_force(s, a, [ms.model(i) for i in range(2)], 0.9)
    nominal = jnp.asarray(np.linspace(-1, 1, len(a)), jnp.float32)  # any nominal backup
    y = losses.robust_backups(CARTPOLE, s, a, ms.params, _value, jnp.float32(0.9), reduction,
                              strength, nominal, jnp.float32(1.0))  # fmt: skip
    expected = {
        "min": per_model.min(1),
        "cvar": per_model.mean(1) if strength == 1.0 else per_model.min(1),
        "contamination": (1 - 0.3) * np.asarray(nominal) + 0.3 * per_model.min(1),
    }[reduction]
    np.testing.assert_allclose(y, expected, rtol=1e-5, atol=1e-5)


def test_episode_scores_and_epopt_keep_the_worst_share_of_episodes():
    rewards = np.ones((5, 2), np.float32)
    done = np.array([[0, 0], [1, 0], [0, 0], [0, 1], [0, 0]], bool)
    scores, closes = losses.episode_scores(
        rewards, done, jnp.array([3.0, 0.0]), jnp.array([10.0, 0.5])
    )
    # env 0: an episode of 3 + 2 = 5 ending at step 1, then one of 3 so far + 10 estimated
    np.testing.assert_allclose(scores[:, 0], [5, 5, 13, 13, 13])
    np.testing.assert_allclose(scores[:, 1], [4, 4, 4, 4, 1.5])  # 4 steps, then 1 + 0.5
    assert closes.sum() == 4  # one row per episode
    keep = losses.epopt_mask(scores, closes, jnp.float32(0.5))  # the worst 2 of 4 episodes
    np.testing.assert_array_equal(keep[:, 1], [True] * 5)
    np.testing.assert_array_equal(keep[:, 0], [False] * 5)
    assert losses.epopt_mask(scores, closes, jnp.float32(1.0)).all()


SMALL = dict(tasks=("CartPole",), max_steps=256, chunk_steps=128, num_envs=4, num_steps=32,
             num_epochs=2, num_minibatches=2, hidden_size=16)  # fmt: skip


def _one_iteration(algo, **changes):
    """``(initial state, state after one iteration)``."""
    config = ACConfig(algo=algo, **{**SMALL, **changes})
    ppo = make_ppo(config, config.uncertainty_sets())
    start = ppo.init(jax.random.key(3), hyperparams_of(config))
    return start, jax.jit(ppo.iteration)(start)[0]


def test_epopt_at_epsilon_one_is_domain_randomisation():
    start, epopt = _one_iteration("epopt", epopt_epsilon=1.0)
    _, dr = _one_iteration("ppo-dr")
    chex.assert_trees_all_close(epopt.params, dr.params, rtol=1e-5, atol=1e-6)
    # it ran: the update moved every layer of both trunks and of the task's heads...
    before, after = start.params["params"], epopt.params["params"]
    moved = jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()), before, after)
    log_std = moved.pop("log_std_0")
    assert all(m > 1e-6 for m in jax.tree.leaves(moved)), moved
    # ...but not the log std: on a discrete task neither the log-probability nor the
    # entropy reads it, so it gets no gradient and stays at its initial 0
    assert log_std == 0.0 and float(jnp.abs(before["log_std_0"]).max()) == 0.0


def test_the_targets_bootstrap_through_truncation_and_not_through_termination():
    config = ACConfig(algo="deep-ropi", **SMALL)
    ppo = make_ppo(config, config.uncertainty_sets())
    state = ppo.init(jax.random.key(0), hyperparams_of(config))
    s = jnp.array([[0.0, 0.1, 0.01, -0.1], [0.0, 0.0, 0.2, 3.0]])  # the second terminates
    rows = s.shape[0]
    nominal = CARTPOLE.default_params
    nxt = jax.vmap(envs.cartpole.transition, in_axes=(0, 0, None))(
        s, jnp.zeros(rows, jnp.int32), nominal
    )
    data = nets_rollout(s, nxt, terminated=[False, True], done=[True, True])
    value = lambda o: ppo.network.apply(state.params, o, 0, method="value")
    for algo in ("ppo", "deep-ropi"):
        ppo = make_ppo(ACConfig(algo=algo, **SMALL), config.uncertainty_sets())
        _, target, _ = ppo_targets(
            ppo, state.params, 0, data, state.tasks[0], state.tasks[0], state.hyperparams
        )
        v_next = value(nxt)
        if algo == "ppo":  # the truncated step bootstraps from the state it reached
            np.testing.assert_allclose(target[0, 0], 1.0 + 0.99 * v_next[0], rtol=1e-5)
        else:  # every model of the set, from the same (s, a); min over them
            ms = ppo.sets[0]
            ys = [
                1.0 + 0.99 * value(envs.cartpole.transition(s[0], 0, ms.model(i)))
                for i in range(len(ms))
            ]
            np.testing.assert_allclose(target[0, 0], min(ys), rtol=1e-5)
        np.testing.assert_allclose(target[1, 0], 1.0, rtol=1e-6)  # terminated: no bootstrap


def nets_rollout(s, nxt, terminated, done):
    """A two-step, one-environment :class:`~robust_options.actor_critic.ppo.Rollout`."""
    from robust_options.actor_critic.ppo import Rollout

    col = lambda x: jnp.asarray(x)[:, None]
    zeros = jnp.zeros((len(s), 1))
    return Rollout(obs=col(s), state=col(s), action=jnp.zeros((len(s), 1), jnp.int32),
                   env_action=jnp.zeros((len(s), 1), jnp.int32), logp=zeros, value=zeros,
                   reward=jnp.ones((len(s), 1)), terminated=col(terminated), done=col(done),
                   next_obs=col(nxt))  # fmt: skip


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(num_minibatches=3), "num_minibatches must be a divisor"),
        (dict(epopt_epsilon=0.0), "epopt_epsilon must be in"),
        (dict(tasks=("Nope",)), "tasks must be one of"),
        (dict(max_steps=10), "max_steps must be at least one iteration"),
        (dict(activation="gelu"), "activation must be"),
    ],
)
def test_bad_configs_are_refused_naming_the_field(changes, message):
    with pytest.raises(ValueError, match=message):
        ACConfig(**{**SMALL, **changes})


def test_a_run_resumes_bit_for_bit_its_normaliser_is_saved_and_its_sweep_uses_it(tmp_path):
    flags = [
        *("--algo", "ppo-dr-worst", "--tasks", "CartPole", "--max-steps", "384"),
        *("--chunk-steps", "128", "--num-envs", "4", "--num-steps", "32", "--num-epochs", "1"),
        *("--num-minibatches", "2", "--hidden-size", "16", "--normalize-observations"),
        *("--seeds", "2", "--eval-episodes", "0"),
    ]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert train.main([*flags, "--out", str(whole)]) == 0
    shutil.copytree(whole, killed)
    shutil.rmtree(killed / "checkpoints" / "3")  # as if killed during the last chunk
    header, *rows = (whole / "metrics.csv").read_text().splitlines(keepends=True)
    chunk = header.rstrip().split(",").index("chunk")
    (killed / "metrics.csv").write_text(
        "".join([header, *(r for r in rows if r.split(",")[chunk] != "3")])
    )
    assert train.main(["--out", str(killed), "--resume", "--eval-episodes", "0"]) == 0
    algorithm, resumed, _ = algorithms.restore(killed)
    _, expected, _ = algorithms.restore(whole)
    chex.assert_trees_all_equal(resumed, expected)
    assert not np.allclose(resumed.tasks[0].obs[0], resumed.tasks[0].obs[1])  # distinct seeds
    seed1 = jax.tree.map(lambda x: x[1], resumed)
    norm = seed1.tasks[0].normalizer
    # 3 chunks of one iteration of 4 environments x 32 steps: each observation counted
    # once, over the empty normaliser's 1e-4 pseudo-count
    np.testing.assert_allclose(float(norm.count), 3 * 4 * 32 + 1e-4, rtol=0, atol=1e-4)
    assert not np.allclose(norm.var, 1.0)
    ppo = algorithm.policy.__self__
    obs = jax.random.normal(jax.random.key(1), (256, 4)) * jnp.array([0.5, 1.0, 0.1, 1.0])
    greedy = jax.vmap(lambda o: algorithm.policy(seed1, 0).act(None, o, ())[0])(obs)
    logits = lambda x: ppo.network.apply(seed1.params, x, 0, method="policy")
    np.testing.assert_array_equal(greedy, jnp.argmax(logits(norm.apply(obs)), -1))
    assert (greedy != jnp.argmax(logits(obs), -1)).any()  # the statistics matter
    out = tmp_path / "sweep"
    assert eval_sweep.main([str(whole), "--episodes", "2", "--out", str(out)]) == 0
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    grid = np.linspace(0.5, 5.0, 10)  # the paper's pole half-lengths
    assert [int(r["seed"]) for r in rows] == [0] * 10 + [1] * 10
    np.testing.assert_allclose([float(r["length"]) for r in rows], np.tile(grid, 2), rtol=1e-6)
    assert {r["agent"] for r in rows} == {"whole"} and {r["task"] for r in rows} == {"CartPole"}
    # each row: its seed's greedy policy on the normalised observations, stepped here by
    # hand on the sweep's two episodes (episode e's reset key: split(split(key(0), 2)[e])[0])
    seeds = [jax.tree.map(lambda x, s=s: x[s], expected) for s in range(2)]
    by_hand = np.array([hand_returns(ppo, state, grid, 2) for state in seeds])
    np.testing.assert_allclose(
        [float(r["mean_return"]) for r in rows], by_hand.mean(-1).ravel(), rtol=1e-6
    )
    np.testing.assert_allclose(
        [float(r["std_return"]) for r in rows], by_hand.std(-1).ravel(), rtol=1e-5, atol=1e-5
    )
    raw = np.array([hand_returns(ppo, state, grid, 2, normalise=False) for state in seeds])
    assert (raw != by_hand).any()  # the normaliser changes the returns the sweep reports


def hand_returns(ppo, state, lengths, episodes, normalise=True):
    """``(lengths, episodes)`` returns of one seed's greedy CartPole policy at each pole
    half-length, each episode stepped to its end by hand: the sweep's episodes (key 0)."""
    env = envs.make("CartPole")
    norm = state.tasks[0].normalizer

    def act(obs):
        x = norm.apply(obs) if normalise else obs
        return jnp.argmax(ppo.network.apply(state.params, x, 0, method="policy"), -1)

    def episode(length, key):
        p = env.default_params.replace(length=length)
        obs, s = env.reset(jax.random.split(key)[0], p)

        def step(carry):
            obs, s, total, _ = carry
            obs, s, reward, terminated, truncated = env.step_env(s, act(obs), p)
            return obs, s, total + reward, terminated | truncated

        return jax.lax.while_loop(lambda c: ~c[3], step, (obs, s, 0.0, False))[2]

    keys = jax.random.split(jax.random.key(0), episodes)
    lengths = jnp.asarray(lengths, jnp.float32)
    return np.asarray(jax.jit(jax.vmap(jax.vmap(episode, (None, 0)), (0, None)))(lengths, keys))


def test_gaussian_sampling_draws_the_density_it_scores():
    spec = nets.ActionSpec(True, 1, high=2.0)
    mean, log_std = jnp.array([0.7]), jnp.array([math.log(0.5)])
    draws = jax.vmap(lambda k: nets.sample(k, mean, log_std, spec))(
        jax.random.split(jax.random.key(0), 20_000)
    )
    assert abs(float(draws.mean()) - 0.7) < 0.02 and abs(float(draws.std()) - 0.5) < 0.02


BOX = "CartPole:length=0.5~5,masscart=0.5~2"


@pytest.mark.parametrize("algo", ["ppo-dr", "ppo-dr-worst", "deep-ropi"])
def test_over_a_box_the_acting_models_are_drawn_inside_it_or_at_its_held_points(algo):
    config = ACConfig(algo=algo, uncertainty=(BOX,), **{**SMALL, "num_envs": 16, "max_steps": 512})
    ppo = make_ppo(config, config.uncertainty_sets())
    ((held,), (task,), hp) = ppo.sets, ppo.natures, hyperparams_of(config)
    drawn = jax.jit(lambda key: nature.start(task, key, hp))(jax.random.key(0))  # none visited
    lengths, carts = np.asarray(drawn.params.length), np.asarray(drawn.params.masscart)
    index = np.asarray(drawn.index)
    if algo == "deep-ropi":  # acts in the nominal model (its backups: over the held points)
        assert (index == nature.DRAWN).all() and np.allclose(lengths, 0.5) and np.allclose(carts, 1)
        return
    assert (np.clip(lengths, 0.5, 5) == lengths).all() and (np.clip(carts, 0.5, 2) == carts).all()
    uniform = index == nature.DRAWN  # a uniform draw from the box itself, not a held point
    assert uniform.any() and len(np.unique(lengths[uniform])) == uniform.sum()
    if algo == "ppo-dr-worst":  # the rest act at the held point of lowest recent return
        worst = index[~uniform]
        assert (~uniform).any() and len(set(worst.tolist())) == 1
        np.testing.assert_allclose(lengths[~uniform], held.values["length"][worst[0]], rtol=1e-6)
