"""The online (robust) actor-critic: robust TD error vs brute force, truncation, seeds, resume,
and the uncertainty set a trainer carries being the one its robust TD error uses."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robust_options import algorithms, envs
from robust_options.algorithm import REQUIRED_METRICS
from robust_options.envs import cartpole, sets
from robust_options.evaluate import evaluate_grid
from robust_options.linear import actor_critic as ac
from robust_options.linear import policies
from robust_options.linear.family import LINEAR
from robust_options.linear.features import CoarseFeatures
from robust_options.linear.rollout import NominalStep, act, asap_policy, reset_actor

GAMMA = 0.9
ENV = envs.make("CartPole")
FEATURES = CoarseFeatures()
PAPER_SET = sets.paper_set("CartPole", 0)


def random_states(n, seed):
    """States with theta_dot near a bin edge, so the models' next states fall in different
    cells; a quarter of them one Euler step from termination."""
    rng = np.random.default_rng(seed)
    s = rng.uniform([-1.0, -1.0, -0.2, -0.06], [1.0, 1.0, 0.2, 0.06], size=(n, 4))
    s[:, 3] += rng.choice([-1.2, -0.4, 0.4, 1.2], size=n)
    s[: n // 4, 2] = 0.205  # theta + tau * theta_dot > 12 degrees for theta_dot > 0.23
    return s.astype(np.float32)


def brute_force_robust_td(s, a, w, model_set):
    """min over models of 1 + gamma (1 - terminated_p) phi(s'_p)^T w, minus phi(s)^T w."""
    targets = []
    for i in range(len(model_set)):
        params = model_set.model(i)
        s_next = cartpole.transition(jnp.asarray(s), jnp.int32(a), params)
        terminated = bool(cartpole.is_terminal(s_next, params))
        bootstrap = 0.0 if terminated else float(FEATURES(s_next) @ w)
        targets.append(1.0 + GAMMA * bootstrap)
    return min(targets) - float(FEATURES(jnp.asarray(s)) @ w), targets


def transitions_from(states, actions):
    n = len(states)
    zeros = jnp.zeros(n)
    return NominalStep(
        state=jnp.asarray(states),
        obs=jnp.asarray(states),
        action=jnp.asarray(actions, jnp.int32),
        reward=jnp.ones(n),
        terminated=jnp.zeros(n, bool),
        next_obs=jnp.asarray(states),  # unused by the robust TD error
        done=jnp.zeros(n, bool),
        episode_return=zeros,
    )


def test_robust_td_error_equals_brute_force_stepping_of_each_model():
    model_set = sets.paper_set("CartPole", seed=0)
    states = random_states(32, seed=0)
    actions = np.arange(32) % 2
    w = jax.random.normal(jax.random.key(0), (FEATURES.size,)) * 5.0
    robust = jax.jit(jax.vmap(lambda t: ac.td_error(ENV, FEATURES, w, t, GAMMA, model_set.params)))(
        transitions_from(states, actions)
    )
    distinct_targets = 0
    for i in range(len(states)):
        expected, targets = brute_force_robust_td(states[i], actions[i], w, model_set)
        np.testing.assert_allclose(robust[i], expected, rtol=1e-5, atol=1e-5)
        distinct_targets += len(set(np.round(targets, 4))) > 1
    assert distinct_targets >= 5  # the models disagree, so the min is not trivial


def test_robust_td_error_of_a_terminating_step_does_not_bootstrap():
    model_set = sets.paper_set("CartPole", seed=0)
    s = np.array([[0.0, 0.0, 0.205, 1.0]], np.float32)  # theta' = 0.225 > 12 degrees
    w = jnp.full(FEATURES.size, 50.0)
    delta = ac.td_error(
        ENV,
        FEATURES,
        w,
        jax.tree.map(lambda x: x[0], transitions_from(s, [1])),
        GAMMA,
        model_set.params,
    )
    np.testing.assert_allclose(delta, 1.0 - 50.0)


def test_td_error_bootstraps_through_truncation_never_through_termination():
    params = ENV.default_params.replace(max_steps_in_episode=1)  # every step is truncated
    policy = policies.init_params(jax.random.key(1), 1, 5, 2, 0.1)
    w = jax.random.normal(jax.random.key(3), (FEATURES.size,))

    @jax.jit
    def step_and_td():
        actor = reset_actor(ENV, params, jax.random.key(0), 4)
        _, t = act(ENV, params, policy, (2.4, 3.0, 0.21, 2.0), actor, jax.random.key(2))
        td = jax.vmap(lambda x: ac.td_error(ENV, FEATURES, w, x, GAMMA, None))
        real_next = jax.vmap(cartpole.transition, in_axes=(0, 0, None))(t.state, t.action, params)
        terminated = t.replace(terminated=jnp.ones(4, bool))
        values = jax.vmap(FEATURES)(real_next) @ w, jax.vmap(FEATURES)(t.obs) @ w
        return t, real_next, td(t), td(terminated), values

    t, real_next, truncated_td, terminated_td, (next_value, value) = step_and_td()
    assert t.done.all() and not t.terminated.any()
    np.testing.assert_allclose(t.next_obs, real_next)  # the real s', not the reset state
    np.testing.assert_allclose(truncated_td, 1.0 + GAMMA * next_value - value, rtol=1e-6)
    np.testing.assert_allclose(terminated_td, 1.0 - value, rtol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"gamma": 1.0}, "gamma"),
        ({"actor_lr": -0.1}, "actor_lr"),
        ({"critic_lr": 0.0}, "critic_lr"),
        ({"num_hyperplanes": -1}, "num_hyperplanes"),
        ({"chunk_steps": 0}, "chunk_steps"),
        ({"max_steps": 0}, "max_steps"),
        ({"num_envs": 2, "chunk_steps": 301, "max_steps": 1200}, "chunk_steps"),
        ({"num_envs": 2, "chunk_steps": 600, "max_steps": 1201}, "max_steps"),
        ({"num_envs": 4, "chunk_steps": 4, "max_steps": 2}, "max_steps"),
        ({"robust": 1}, "robust"),
        ({"bins": (1, 1, 8)}, "bin_lows"),
        ({"partition_scale": (1.0, 1.0, 0.0, 1.0)}, "partition_scale"),
    ],
)
def test_bad_config_names_the_field_and_value(kwargs, field):
    with pytest.raises(ValueError, match=f"{field} must be .* got"):
        ac.ActorCriticConfig(**kwargs)


def test_the_three_agents_differ_by_two_switches():
    assert ac.agent_config("misspecified").num_hyperplanes == 0
    assert ac.agent_config("asap") == ac.ActorCriticConfig(num_hyperplanes=1, robust=False)
    assert ac.agent_config("robust-asap", gamma=0.95).robust
    with pytest.raises(ValueError, match="agent"):
        ac.agent_config("dqn")
    with pytest.raises(ValueError, match="overrides must be free of the fields 'asap' sets"):
        ac.agent_config("asap", robust=True)


def test_the_family_builds_each_agent_from_its_name_and_validates():
    assert LINEAR.algos == ("misspecified", "asap", "robust-asap")
    for algo, switches in ac.AGENTS.items():
        algorithm = algorithms.make_train(algo, {"gamma": 0.95})
        assert algorithm.config == ac.ActorCriticConfig(**switches, gamma=0.95)
        assert {name: getattr(algorithm.config, name) for name in LINEAR.fixed} == switches
        assert algorithm.num_chunks == algorithm.config.num_chunks
    with pytest.raises(ValueError, match="gamma must be"):
        algorithms.make_train("asap", {"gamma": 1.0})


SMALL = {"max_steps": 1200, "chunk_steps": 600, "num_envs": 2}


def checkpoint(state):
    """The runner state as plain arrays (what a checkpoint stores): keys as their data."""
    is_key = lambda x: jnp.issubdtype(x.dtype, jax.dtypes.prng_key)
    return jax.tree.map(lambda x: jax.random.key_data(x) if is_key(x) else x, state)


def restore(saved):
    return saved.replace(key=jax.random.wrap_key_data(jnp.asarray(saved.key)))


def test_seeds_are_distinct_reproducible_and_chunks_resume_exactly():
    trainer = ac.make_actor_critic(ac.agent_config("robust-asap", **SMALL), PAPER_SET)
    keys = jax.random.split(jax.random.key(0), 3)
    keys = jnp.stack([keys[0], keys[1], keys[0]])  # seeds 0 and 2 are the same
    state = jax.vmap(trainer.start)(keys)
    chunk = jax.jit(jax.vmap(trainer.run_chunk))
    middle, _ = chunk(state)
    state, second = chunk(middle)
    resumed, again = chunk(restore(jax.device_get(checkpoint(middle))))
    for a, b in zip(
        jax.tree.leaves(checkpoint(state)), jax.tree.leaves(checkpoint(resumed)), strict=True
    ):
        np.testing.assert_array_equal(a, b)  # a run resumed from a checkpoint is exact
    np.testing.assert_array_equal(second["td_error_abs"], again["td_error_abs"])
    final, metrics = jax.jit(jax.vmap(trainer.train))(keys)
    for a, b in zip(
        jax.tree.leaves(checkpoint(state)), jax.tree.leaves(checkpoint(final)), strict=True
    ):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)  # train == init + chunks
    np.testing.assert_allclose(metrics["td_error_abs"][:, 1], second["td_error_abs"], rtol=1e-4)
    critic = np.asarray(final.critic)
    np.testing.assert_array_equal(critic[0], critic[2])
    assert not np.allclose(critic[0], critic[1])
    assert not np.allclose(final.policy.chi[0], final.policy.chi[1])
    assert int(second["env_steps"][0]) == 1200
    assert np.isfinite(second["td_error_abs"]).all() and (second["chunk_episodes"] > 0).all()


def test_a_run_is_chunks_of_chunk_steps_env_steps_the_last_maybe_shorter():
    config = ac.agent_config("asap", max_steps=1000, chunk_steps=400, num_envs=4)
    assert (config.num_updates, config.chunk_updates, config.num_chunks) == (250, 100, 3)
    assert config.notes() == (
        "3 chunks of 400 env steps, the last of 200 (max_steps 1000 is not a multiple of "
        "chunk_steps)",
    )
    default = ac.agent_config("asap")  # 10 chunks of 20k updates of one environment
    assert (default.num_chunks, default.chunk_updates, default.notes()) == (10, 20_000, ())
    longer = ac.agent_config("asap", max_steps=100, chunk_steps=1000)  # a chunk is at most the run
    assert (longer.num_chunks, longer.chunk_updates, longer.notes()) == (1, 100, ())


def test_the_steps_past_max_steps_change_nothing():
    """max_steps 500 in chunks of 200 (2 environments): the last chunk's 50 updates past the
    run are masked, so the run ends as one in chunks of 100 does, after exactly 500 steps."""
    shape = {"max_steps": 500, "num_envs": 2}
    short, whole = (
        ac.make_actor_critic(ac.agent_config("robust-asap", **shape, chunk_steps=n), PAPER_SET)
        for n in (200, 100)
    )
    assert (short.num_chunks, whole.num_chunks) == (3, 5) and short.notes and not whole.notes
    (a, m), (b, n) = (jax.jit(t.train)(jax.random.key(0)) for t in (short, whole))
    assert m["env_steps"].tolist() == [200, 400, 500] and n["env_steps"].tolist()[-1] == 500
    for x, y in zip(jax.tree.leaves(checkpoint(a)), jax.tree.leaves(checkpoint(b)), strict=True):
        np.testing.assert_array_equal(x, y)
    # the last chunk reports its 50 updates within the run: whole's last chunk
    np.testing.assert_array_equal(m["chunk_episodes"][-1], n["chunk_episodes"][-1])
    for name in ("chunk_return", "td_error_abs", "value", "entropy"):
        np.testing.assert_allclose(m[name][-1], n[name][-1], rtol=1e-6, err_msg=name)


def test_greedy_policy_drives_evaluate_grid():
    config = ac.agent_config("misspecified", **SMALL)
    state = ac.make_actor_critic(config, PAPER_SET).start(jax.random.key(0))
    grid = sets.grid(ENV.default_params, length=[0.5, 2.0]).params
    greedy = asap_policy(state.policy, config.partition_scale, greedy=True)
    returns, lengths = evaluate_grid(ENV, greedy, grid, jax.random.key(1), 4)
    assert returns.shape == (2, 4)
    # always pushing the same way drops the pole within a few dozen steps
    assert (returns < 60).all() and (returns == lengths).all()


def test_trainer_policy_is_the_asap_draw_and_chunks_report_the_required_flags():
    config = ac.agent_config("asap", **SMALL)
    trainer = ac.make_actor_critic(config, PAPER_SET)
    state = trainer.start(jax.random.key(0))
    obs = jnp.array([0.1, -0.2, 0.05, 0.3])
    keys = jax.random.split(jax.random.key(1), 8)
    draw = lambda policy: jax.vmap(lambda k: policy.act(k, obs, policy.start(None))[0])(keys)
    expected = draw(asap_policy(state.policy, config.partition_scale))
    np.testing.assert_array_equal(draw(trainer.policy(state, 0)), expected)
    _, metrics = jax.jit(trainer.run_chunk)(state)
    assert set(REQUIRED_METRICS) <= set(metrics) and trainer.tasks == ("CartPole",)
    assert not bool(metrics["nonfinite_loss"]) and not bool(metrics["done"])
    diverged = state.replace(critic=jnp.full_like(state.critic, jnp.nan))
    assert bool(jax.jit(trainer.run_chunk)(diverged)[1]["nonfinite_loss"])


def one_step_critic_by_hand(state, model_set, lr, gamma):
    """``w + lr * delta * phi(s)``, ``delta`` brute-forced over ``model_set`` for action 0."""
    s = state.actor.env_state.physics[0]
    targets = []
    for i in range(len(model_set)):
        params = model_set.model(i)
        s_next = cartpole.transition(s, jnp.int32(0), params)
        done = bool(cartpole.is_terminal(s_next, params))
        targets.append(1.0 + gamma * (0.0 if done else float(FEATURES(s_next) @ state.critic)))
    delta = min(targets) - float(FEATURES(s) @ state.critic)
    return np.asarray(state.critic) + lr * delta * np.asarray(FEATURES(s))


def pushing_left_from(state, s):
    """``state`` acting from physical state ``s`` with a policy that always pushes left."""
    env_state = state.actor.env_state.replace(physics=jnp.asarray(s)[None])
    actor = state.actor.replace(env_state=env_state, obs=jnp.asarray(s)[None])
    policy = state.policy.replace(chi=jnp.array([[50.0, -50.0], [50.0, -50.0]]))
    return state.replace(actor=actor, policy=policy)


# Long poles only: none of them is the 0.5 m nominal the paper's set holds.
LONG_POLES = sets.from_values(ENV.default_params, length=[4.0, 5.0])


@pytest.mark.parametrize("source", ["make_train", "family"])
def test_the_trainer_carries_the_set_its_robust_td_error_used(source):
    """One step's critic update equals the one brute-forced over the trainer's own set."""
    one_step = {"max_steps": 1, "chunk_steps": 1, "gamma": GAMMA}
    if source == "make_train":
        trainer = ac.make_actor_critic(ac.agent_config("robust-asap", **one_step), LONG_POLES)
        assert trainer.sets["CartPole"] is LONG_POLES
        model_set, other = LONG_POLES, PAPER_SET
    else:
        trainer = algorithms.make_train("robust-asap", one_step)
        model_set, other = trainer.sets["CartPole"], LONG_POLES
        chex.assert_trees_all_close(model_set.params, PAPER_SET.params)
    # V decreasing in theta_dot's bin: the worst model is the shortest pole, whose next
    # theta_dot crosses the bin edge at 0.4 (a 4-5 m pole's does not)
    start = trainer.start(jax.random.key(0)).replace(critic=-jnp.arange(40.0))
    start = pushing_left_from(start, [0.0, 0.0, 0.01, 0.3])
    after, _ = jax.jit(trainer.run_chunk)(start)
    lr = float(start.hyperparams.critic_lr)
    by_hand = one_step_critic_by_hand(start, model_set, lr, GAMMA)
    np.testing.assert_allclose(after.critic, by_hand, rtol=1e-6)
    assert np.abs(one_step_critic_by_hand(start, other, lr, GAMMA) - by_hand).max() > 0.1


def test_a_non_robust_agent_carries_the_set_but_its_td_error_ignores_it():
    config = ac.agent_config("asap", max_steps=50, chunk_steps=50)
    other = sets.from_values(ENV.default_params, length=[0.5, 5.0])
    runs = [ac.make_actor_critic(config, model_set) for model_set in (PAPER_SET, other)]
    assert runs[1].sets["CartPole"] is other
    (a, _), (b, _) = (jax.jit(t.train)(jax.random.key(0)) for t in runs)
    np.testing.assert_array_equal(a.critic, b.critic)


def test_a_set_of_another_environment_is_refused():
    with pytest.raises(ValueError, match="uncertainty_set must be a set of CartPoleParams"):
        ac.make_actor_critic(ac.agent_config("asap"), sets.paper_set("Acrobot", 0))
