"""Batch ROPI on a small finite robust MDP, where every quantity has an exact answer.

The finite MDP plugs into the same :func:`robust_options.robust.robust_target` as CartPole:
a model is a transition tensor ``P (S, A, S)``, "stepping" state ``s`` with action ``a``
gives the next-state distribution ``P[s, a]``, and the bootstrap value of a distribution
is its expectation, so the backup is ``min_p r(s, a) + gamma P_p[s, a] @ V``, the
(s, a)-rectangular robust operator ``sigma`` of the paper's Background.
"""

import warnings
from functools import partial

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from robust_options import algorithms, envs
from robust_options.algorithm import REQUIRED_METRICS
from robust_options.envs import sets
from robust_options.linear import policies, ropi
from robust_options.linear.features import CoarseFeatures
from robust_options.robust import robust_target

S, A, M, GAMMA = 6, 2, 3, 0.9


class FiniteModels:
    """A finite MDP in the environment protocol ``robust_target`` uses (rewards observed)."""

    @staticmethod
    def transition(s, a, P):
        return P[s, a]  # the next-state distribution under model P

    @staticmethod
    def is_terminal(dist, P):
        return jnp.zeros((), bool)


def finite_mdp(seed):
    """NominalStep tensors of ``M`` models that disagree strongly, rewards, start distribution."""
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.full(S, 0.3), size=(M, S, A))
    R = rng.uniform(-1.0, 1.0, size=(S, A))
    mu = rng.dirichlet(np.ones(S))
    return jnp.asarray(P), jnp.asarray(R), jnp.asarray(mu)


def pairs():
    s, a = np.meshgrid(np.arange(S), np.arange(A), indexing="ij")
    return jnp.asarray(s.ravel()), jnp.asarray(a.ravel())


def sample_backup(P, R, phi):
    """``w -> r(s, a) + gamma min_p P_p[s, a] @ (Phi w)`` at every pair, via ``robust_target``."""
    s, a = pairs()

    def backup(w):
        v = phi @ w
        one = lambda s_, a_: robust_target(
            FiniteModels,
            s_,
            a_,
            P,
            lambda dist, _: dist @ v,
            jnp.float64(GAMMA),  # strongly typed: robust_target would round a float to f32
            observed=(R[s_, a_], jnp.zeros((), bool)),
        )
        return jax.vmap(one)(s, a)

    return backup


def robust_vi(P, R, pi, iters=3000):
    """Exact robust policy evaluation ``V = sum_a pi (R + gamma min_p P_p V)`` (float64)."""
    P, R, pi = (np.asarray(x, np.float64) for x in (P, R, pi))
    v = np.zeros(S)
    for _ in range(iters):
        v = (pi * (R + GAMMA * (P @ v).min(axis=0))).sum(1)
    return v


@jax.jit
def policy_probs(policy):
    return jax.vmap(policies.action_probs, in_axes=(None, 0))(policy, jnp.eye(S))


def random_policy(seed, k=2):
    return policies.init_params(jax.random.key(seed), k, S, A, 1.0)


@pytest.fixture(autouse=True)
def float64():
    with jax.enable_x64(True):
        yield


@jax.jit
def tabular_rpvi(P, R, weights):
    """RPVI with tabular features, samples at every pair with ``weights``."""
    s, _ = pairs()
    phi = jnp.eye(S)
    project = ropi.projection(phi[s], weights, 1e-12)
    return ropi.rpvi(project, sample_backup(P, R, phi), jnp.zeros(S), 2000, 1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_rpvi_fixed_point_with_tabular_features_is_exact_robust_value_iteration(seed):
    P, R, _ = finite_mdp(seed)
    policy = random_policy(seed)
    pi = policy_probs(policy)
    s, a = pairs()
    d = jnp.asarray(np.random.default_rng(seed).dirichlet(np.ones(S)))
    weights = d[s] * pi[s, a]  # D(x, a) = d(x) pi(a | x): the projection averages over pi
    w, diag = tabular_rpvi(P, R, weights)
    assert bool(diag.converged) and 0 < float(diag.contraction) <= GAMMA + 1e-3  # roundoff
    np.testing.assert_allclose(w, robust_vi(P, R, pi), rtol=1e-8, atol=1e-8)
    nominal = robust_vi(P[:1], R, pi)  # model 0 alone: a different (larger) value
    assert np.all(np.asarray(w) <= nominal + 1e-9) and np.abs(w - nominal).max() > 1e-2


def test_projected_robust_operator_contracts_in_sup_norm():
    P, R, _ = finite_mdp(2)
    pi = policy_probs(random_policy(2))
    s, a = pairs()
    phi = jnp.eye(S)
    project = ropi.projection(phi[s], pi[s, a] / S, 1e-12)
    backup = sample_backup(P, R, phi)
    T = jax.jit(jax.vmap(lambda w: project @ backup(w)))
    keys = jax.random.split(jax.random.key(0), 3)
    scale = jnp.exp(jax.random.uniform(keys[0], (200, 1), minval=-3, maxval=3))
    w1 = scale * jax.random.normal(keys[1], (200, S))
    w2 = (
        w1
        + scale
        * jax.random.normal(keys[2], (200, S))
        * jnp.where(jnp.arange(200) % 2, 1.0, 1e-3)[:, None]
    )
    ratio = np.abs(T(w1) - T(w2)).max(1) / np.abs(w1 - w2).max(1)
    assert ratio.max() <= GAMMA + 1e-9
    assert ratio.max() > 0.5 * GAMMA  # the bound is nearly attained: the test has teeth


def test_rpvi_on_coarse_cartpole_features_contracts():
    """One-hot features aggregate states, so ``Pi T`` contracts with sampled CartPole data."""
    with jax.enable_x64(False):
        env, features = envs.make("CartPole"), CoarseFeatures()
        models = sets.paper_set("CartPole", seed=0).params
        rng = np.random.default_rng(0)
        states = jnp.asarray(rng.uniform(-0.2, 0.2, size=(400, 4)), jnp.float32)
        actions = jnp.asarray(rng.integers(0, 2, size=400))
        phi = jax.vmap(features)(states)

        def backup(w):
            value = lambda s_next, p: features(s_next) @ w
            return jax.vmap(lambda s, a: robust_target(env, s, a, models, value, 0.99))(
                states, actions
            )

        project = ropi.projection(phi, jnp.full(400, 1 / 400), 1e-3)
        T = jax.jit(jax.vmap(lambda w: project @ backup(w)))
        w1 = 30 * jax.random.normal(jax.random.key(1), (50, features.size))
        w2 = 30 * jax.random.normal(jax.random.key(2), (50, features.size))
        ratio = np.abs(T(w1) - T(w2)).max(1) / np.abs(w1 - w2).max(1)
        assert ratio.max() <= 0.99 + 1e-5


def diverging_rpvi():
    """One feature, 1 at state 0 and 2 at state 1; samples only at 0, which moves to 1.

    ``w <- 1 + gamma * 2 w``: with ``gamma = 0.9`` the projected operator expands by 1.8
    (off-policy sampling breaks Tamar et al.'s Assumption 2).
    """
    P = jnp.zeros((1, 2, 1, 2)).at[:, :, :, 1].set(1.0)
    phi = jnp.array([[1.0], [2.0]])
    s, a = jnp.array([0]), jnp.array([0])
    one = lambda w: robust_target(
        FiniteModels,
        s[0],
        a[0],
        P,
        lambda dist, _: dist @ (phi @ w),
        GAMMA,
        observed=(jnp.ones(()), jnp.zeros((), bool)),
    )
    return ropi.projection(phi[s], jnp.ones(1), 1e-12), lambda w: one(w)[None]


def test_rpvi_warns_and_returns_nan_when_it_does_not_contract():
    project, backup = diverging_rpvi()
    with pytest.warns(ropi.RpviWarning, match="did not converge|without converging"):
        w, diag = jax.jit(lambda w0: ropi.rpvi(project, backup, w0, 50, 1e-8))(jnp.zeros(1))
        jax.effects_barrier()
    assert np.isnan(w).all() and not bool(diag.converged)
    np.testing.assert_allclose(diag.contraction, 2 * GAMMA, rtol=1e-6)
    assert int(diag.iterations) == 50


def lemma1_exact(policy, P, R, mu, distribution="robust"):
    """Lemma 1's gradient with exact ``Q`` and the robust (or a nominal) state distribution."""
    v = jnp.asarray(robust_vi(P, R, policy_probs(policy)))
    return (*_lemma1(policy, P, R, mu, v, distribution), v)


@partial(jax.jit, static_argnums=5)
def _lemma1(policy, P, R, mu, v, distribution):
    pi = policy_probs(policy)
    expected_next = jnp.einsum("msat,t->msa", P, v)
    q = R + GAMMA * expected_next.min(0)
    if distribution == "robust":
        worst = jnp.argmin(expected_next, axis=0)  # p_min per (s, a)
        p_min = jnp.take_along_axis(P, worst[None, :, :, None], axis=0)[0]
    else:
        p_min = P[0]
    chain = jnp.einsum("sa,sat->st", pi, p_min)
    d_hat = jnp.linalg.solve((jnp.eye(S) - GAMMA * chain).T, mu)
    return ropi.robust_policy_gradient(policy, jnp.eye(S), d_hat, q), d_hat, q


def robust_objective(flat, unravel, P, R, mu):
    """``J = mu^T V^pi``, the robust value from the start distribution, by robust VI."""
    pi = policy_probs(unravel(flat))

    def body(_, v):
        return (pi * (R + GAMMA * jnp.einsum("msat,t->msa", P, v).min(0))).sum(1)

    return mu @ jax.lax.fori_loop(0, 600, body, jnp.zeros(S))


@pytest.mark.parametrize("seed", [0, 3])
def test_robust_policy_gradient_equals_finite_differences_of_the_robust_objective(seed):
    P, R, mu = finite_mdp(seed)
    policy = random_policy(10 + seed)
    gradient, *_ = lemma1_exact(policy, P, R, mu)
    flat, unravel = ravel_pytree(policy)
    J = lambda f: robust_objective(f, unravel, P, R, mu)
    eps = 1e-6
    central = jax.jit(jax.vmap(lambda e: (J(flat + eps * e) - J(flat - eps * e)) / (2 * eps)))
    fd = np.asarray(central(jnp.eye(flat.size)))
    exact = np.asarray(ravel_pytree(gradient)[0])
    np.testing.assert_allclose(exact, fd, rtol=1e-5, atol=1e-7)
    nominal, *_ = lemma1_exact(policy, P, R, mu, distribution="nominal")
    # the robust state distribution matters: the nominal one gives a different gradient
    assert np.abs(np.asarray(ravel_pytree(nominal)[0]) - fd).max() > 100 * 1e-5 * np.abs(fd).max()


@jax.jit
def compatible_gradient(policy, d_hat, q, v):
    """Lemma 2's gradient: ``f_w`` fitted to the advantage at every pair, weights ``d_hat pi``."""
    pi = policy_probs(policy)
    s, a = pairs()
    psi = jnp.eye(S)[s]
    scores = jax.vmap(ropi.compatible_features, in_axes=(None, 0, 0))(policy, psi, a)
    weights = d_hat[s] * pi[s, a]
    w_c = ropi.fit_compatible(scores, weights, q[s, a] - v[s], 1e-12)
    f = (scores @ w_c).reshape(S, A)
    return ropi.robust_policy_gradient(policy, jnp.eye(S), d_hat, f), f


@pytest.mark.parametrize("k", [0, 2])
def test_compatible_critic_gives_the_same_gradient(k):
    """Lemma 2: ``f_w = w^T grad log pi`` fitted under ``d_hat pi`` replaces ``Q`` exactly."""
    P, R, mu = finite_mdp(4)
    policy = random_policy(4, k)
    gradient, d_hat, q, v = lemma1_exact(policy, P, R, mu)
    compatible, f = compatible_gradient(policy, d_hat, q, v)
    exact, approx = ravel_pytree(gradient)[0], ravel_pytree(compatible)[0]
    np.testing.assert_allclose(approx, exact, rtol=1e-6, atol=1e-9)
    if k == 0:  # a state-independent policy's f_w cannot be the advantage, yet the gradient is
        assert np.abs(f - (q - v[:, None])).max() > 0.1


SMALL = {"num_envs": 4, "rollout_steps": 50, "max_steps": 800, "chunk_steps": 400}


def test_ropi_on_cartpole_converges_each_rpvi_and_seeds_differ():
    with jax.enable_x64(False):
        algorithm = algorithms.make_train("ropi", {**SMALL, "actor_lr": 5.0})
        trainer = algorithm
        chex.assert_trees_all_close(
            trainer.sets["CartPole"].params, sets.paper_set("CartPole", 0).params
        )
        keys = jax.vmap(jax.random.key)(jnp.array([0, 1, 0]))  # seeds 0 and 2 are the same
        state, metrics = jax.jit(jax.vmap(trainer.train))(keys)
        np.testing.assert_array_equal(state.policy.chi[0], state.policy.chi[2])
        assert (np.asarray(metrics["rpvi_failures"]) == 0).all()
        assert (np.asarray(metrics["rpvi_contraction"]) < 1.0).all()
        assert (np.asarray(metrics["grad_norm"]) > 0).all()
        assert np.isfinite(np.asarray(state.critic)).all()
        assert not np.allclose(state.policy.chi[0], state.policy.chi[1])
        np.testing.assert_array_equal(metrics["env_steps"][:, -1], 2 * 2 * 4 * 50)
        assert set(REQUIRED_METRICS) <= set(metrics)
        assert not np.asarray(metrics["nonfinite_loss"]).any()
        assert not np.asarray(metrics["done"]).any()


def test_ropi_backs_up_over_the_set_it_carries():
    """Robust over the nominal alone is non-robust ROPI, bit for bit; another set is not."""
    with jax.enable_x64(False):
        nominal = envs.make("CartPole").default_params
        model_sets = {
            "nominal": sets.from_values(nominal, length=[0.5]),
            "long": sets.from_values(nominal, length=[4.0, 5.0]),
        }
        one = {"num_envs": 2, "rollout_steps": 20, "max_steps": 40, "chunk_steps": 40}
        runs = {name: ropi.make_ropi(ropi.RopiConfig(**one), s) for name, s in model_sets.items()}
        runs["non-robust"] = ropi.make_ropi(
            ropi.RopiConfig(robust=False, **one), model_sets["long"]
        )
        assert all(runs[n].sets["CartPole"] is model_sets[n] for n in model_sets)
        assert runs["non-robust"].sets["CartPole"] is model_sets["long"]
        critic = {n: jax.jit(t.train)(jax.random.key(0))[0].critic for n, t in runs.items()}
        np.testing.assert_array_equal(critic["nominal"], critic["non-robust"])
        assert np.abs(critic["long"] - critic["nominal"]).max() > 1e-2


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"rpvi_tol": 0.0}, "rpvi_tol"),
        ({"rollout_steps": 0}, "rollout_steps"),
        ({"ridge": -1.0}, "ridge"),
        ({"gamma": -0.1}, "gamma"),
        ({"chunk_steps": 0}, "chunk_steps"),
        ({"max_steps": 3199}, "max_steps"),  # less than one iteration, 16 x 200 env steps
    ],
)
def test_bad_config_names_the_field_and_value(kwargs, field):
    with pytest.raises(ValueError, match=f"{field} must be .* got"):
        ropi.RopiConfig(**kwargs)


def test_a_run_is_whole_iterations_in_chunks_of_chunk_steps_the_last_maybe_shorter():
    config = ropi.RopiConfig(num_envs=2, rollout_steps=20, max_steps=130, chunk_steps=100)
    assert config.steps_per_iteration == 40 and config.num_iterations == 3
    assert config.chunk_iterations == 2 and config.num_chunks == 2
    (note,) = config.notes()
    assert (
        note
        == "3 iterations of 40 env steps (120 of max_steps 130), in 2 chunks of 2, the last of 1"
    )
    assert ropi.RopiConfig().num_chunks == 10 and ropi.RopiConfig().chunk_iterations == 10
    assert ropi.RopiConfig().notes() == ()
    # a chunk is at least one iteration, at most the run
    assert (
        ropi.RopiConfig(num_envs=2, rollout_steps=20, max_steps=80, chunk_steps=1).chunk_iterations
        == 1
    )
    assert (
        ropi.RopiConfig(num_envs=2, rollout_steps=20, max_steps=80, chunk_steps=10**6).num_chunks
        == 1
    )


def plain(state):
    """``state`` as plain arrays: keys as their data."""
    is_key = lambda x: jnp.issubdtype(x.dtype, jax.dtypes.prng_key)
    return jax.tree.map(lambda x: jax.random.key_data(x) if is_key(x) else x, state)


def test_the_iterations_past_max_steps_change_nothing():
    """max_steps of 3 iterations in chunks of 2: the last chunk's second iteration is
    masked, so the run ends as one in chunks of 1 does, after exactly 3 iterations."""
    with jax.enable_x64(False):
        shape = {"num_envs": 2, "rollout_steps": 20, "max_steps": 120}
        short = algorithms.make_train("ropi", {**shape, "chunk_steps": 80})
        whole = algorithms.make_train("ropi", {**shape, "chunk_steps": 40})
        assert (short.num_chunks, whole.num_chunks) == (2, 3)
        assert short.notes == ("3 iterations of 40 env steps, in 2 chunks of 2, the last of 1",)
        key = jax.random.key(3)
        with warnings.catch_warnings():
            warnings.simplefilter("error", ropi.RpviWarning)
            (a, m), (b, n) = (jax.jit(t.train)(key) for t in (short, whole))
        assert m["env_steps"].tolist() == [80, 120] and n["env_steps"].tolist() == [40, 80, 120]
        for x, y in zip(jax.tree.leaves(plain(a)), jax.tree.leaves(plain(b)), strict=True):
            np.testing.assert_array_equal(x, y)
        # the last chunk reports its one iteration within the run: whole's last chunk
        for name in ("chunk_episodes", "rpvi_failures", "rpvi_residual", "rpvi_contraction"):
            np.testing.assert_array_equal(m[name][-1], n[name][-1], err_msg=name)
        for name in ("chunk_return", "td_error_abs", "value", "rpvi_iterations", "grad_norm"):
            np.testing.assert_allclose(m[name][-1], n[name][-1], rtol=1e-6, err_msg=name)
