"""The projected-gradient inner minimum over a box of models against dense grids."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import GAMMA, random_states

from robust_options import envs, robust
from robust_options.envs import boxes, sets

BOXES = {  # the paper's 1-D ranges, and a second field beside each
    ("CartPole", 1): {"length": (0.5, 5.0)},
    ("CartPole", 2): {"length": (0.5, 5.0), "masspole": (0.05, 1.0)},
    ("Acrobot", 1): {"link_mass_1": (1.0, 5.0)},
    ("Acrobot", 2): {"link_mass_1": (1.0, 5.0), "link_com_pos_1": (0.25, 0.75)},
}
STATES = 64
REL = 1e-3


def random_mlp(env, seed=0, hidden=16):
    """``next_value(s', p)``: a fixed random tanh network of the observation, steep enough
    that the backup varies over the box by about 10% of its size (checked below)."""
    k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
    w1 = 2.0 * jax.random.normal(k1, (env.observation_size, hidden))
    b1 = jax.random.normal(k2, (hidden,))
    w2 = 5.0 * jax.random.normal(k3, (hidden,)) / np.sqrt(hidden)
    return lambda s_next, p: jnp.tanh(env.observation(s_next, p) @ w1 + b1) @ w2


def dense_grid(nominal, box):
    """1,000 evenly spaced models in 1-D, 32 x 32 = 1,024 in 2-D (ends included)."""
    n = 1000 if len(box) == 1 else 32
    return sets.grid(nominal, **{f: np.linspace(*r, n) for f, r in box.items()})


def switching(env, nominal, box):
    """:data:`STATES` transitions from wide random states whose termination differs between
    the box's two ends (so it switches inside the box), out of 16,384 drawn."""
    s = random_states(env, jax.random.key(5), 16384)
    a = jax.random.randint(jax.random.key(6), (16384,), 0, env.num_actions(nominal))
    ends = [nominal.replace(**{f: r[i] for f, r in box.items()}) for i in (0, 1)]
    done = [
        jax.vmap(lambda s, a, p=p: env.is_terminal(env.transition(s, a, p), p))(s, a) for p in ends
    ]
    (rows,) = np.nonzero(np.asarray(done[0] != done[1]))
    assert rows.size >= STATES, rows.size
    return s[rows[:STATES]], a[rows[:STATES]]


def transitions(env, nominal, observed, box=None):
    if box is not None:
        s, a = switching(env, nominal, box)
    else:
        s = random_states(env, jax.random.key(3), STATES)
        a = jax.random.randint(jax.random.key(4), (STATES,), 0, env.num_actions(nominal))
    if not observed:
        return s, a, None
    s_next = jax.vmap(lambda s, a: env.transition(s, a, nominal))(s, a)
    terminated = jax.vmap(lambda x: env.is_terminal(x, nominal))(s_next)
    reward = jax.vmap(lambda x, d: env.reward(x, d, nominal))(s_next, terminated)
    return s, a, (reward, terminated)


@functools.cache
def searched(name, dims, observed, integrator="euler", switch=False):
    """PGD's minimum, its model's backup recomputed, the grid's backups and the starts'."""
    env = envs.make(name)
    nominal = env.default_params
    if name == "CartPole":
        nominal = nominal.replace(kinematics_integrator=integrator)
    box = BOXES[(name, dims)]
    made = boxes.box(nominal, **box)
    starts = robust.box_starts(dims)
    value = random_mlp(env)
    grid = dense_grid(nominal, box).params
    at_starts = made.at_unit(starts)

    @jax.jit
    def run(s, a, observed):
        def one(s, a, obs):
            found, u = robust.box_inner_min(env, s, a, made, value, GAMMA, starts, observed=obs)
            model = made.at_unit(u[None])
            again = robust.per_model_backups(env, s, a, model, value, GAMMA, obs)[0]
            on_grid = robust.per_model_backups(env, s, a, grid, value, GAMMA, obs)
            on_starts = robust.per_model_backups(env, s, a, at_starts, value, GAMMA, obs)
            terminated = robust.model_outcomes(env, s, a, grid, obs)[2]
            return found, u, again, on_grid, on_starts, terminated

        return jax.vmap(one)(s, a, observed)

    out = run(*transitions(env, nominal, observed, box if switch else None))
    return jax.tree.map(np.asarray, out)


CASES = [(n, d, o) for (n, d) in BOXES for o in (False, True)]


@pytest.mark.parametrize(("name", "dims", "observed"), CASES)
def test_inner_min_is_within_1e3_of_a_dense_grids_min(name, dims, observed):
    found, u, again, on_grid, _, _ = searched(name, dims, observed)
    grid_min = on_grid.min(axis=1)
    tol = REL * np.abs(grid_min) + 1e-6
    assert np.all(found <= grid_min + tol), (found - grid_min)[found > grid_min + tol]
    # the value is a model's of the box, not an artefact: the point is inside and its
    # backup, recomputed by the finite-set operator, is the one reported
    assert np.all((u >= 0) & (u <= 1))
    np.testing.assert_allclose(again, found, rtol=1e-6, atol=1e-6)
    if dims == 1:  # 1,000 points leave nothing lower to find between them
        assert np.all(found >= grid_min - tol)
    # the box matters: a search that returned any point would fail the checks above
    spread = on_grid.max(axis=1) - grid_min
    assert np.median(spread) > 50 * np.median(tol)


@pytest.mark.parametrize(("name", "dims"), list(BOXES))
def test_inner_min_is_never_above_its_starts_min(name, dims):
    found, _, _, _, on_starts, _ = searched(name, dims, False)
    least = on_starts.min(axis=1)  # a batch of models: another graph, rounded alike to
    # about 1 ulp of the backup's terms (a reward of 1 and gamma V), not of their sum
    assert np.all(found <= least + 1e-6 * np.maximum(np.abs(least), 1.0))


@pytest.mark.parametrize(
    ("name", "integrator"), [("CartPole", "semi-implicit"), ("Acrobot", "euler")]
)
def test_terminations_switching_inside_the_box_are_handled(name, integrator):
    # semi-implicit Euler: the next angle depends on the pole length, so near the
    # threshold some lengths terminate and others do not (Acrobot's goal height likewise)
    found, _, _, on_grid, _, terminated = searched(name, 1, False, integrator, switch=True)
    assert np.all(terminated.any(axis=1) & ~terminated.all(axis=1))
    grid_min = on_grid.min(axis=1)
    assert np.all(found <= grid_min + REL * np.abs(grid_min) + 1e-6)


def test_the_descent_finds_an_interior_minimum_that_no_start_is_near():
    # V(s', p) is a bowl in the params with its bottom at u* = (0.3, 0.7): every start
    # (the 4 vertices and the centre) is at least 0.28 from it, so returning the starts'
    # minimum fails by the bowl's depth there.
    env = envs.make("CartPole")
    made = boxes.box(env.default_params, length=(0.5, 5.0), masspole=(0.05, 0.5))
    bottom = np.array([0.3, 0.7])
    centre = made.from_unit(bottom)

    def value(s_next, p):
        return 100.0 * (
            ((p.length - centre[0]) / 4.5) ** 2 + ((p.masspole - centre[1]) / 0.45) ** 2
        )

    starts = robust.box_starts(2, random_starts=0)
    assert np.min(np.linalg.norm(starts - bottom, axis=1)) > 0.28
    s = jax.vmap(lambda k: env.reset(k, env.default_params)[1].physics)(
        jax.random.split(jax.random.key(0), 8)
    )
    a = jnp.arange(8) % 2
    inner = jax.vmap(lambda s, a: robust.box_inner_min(env, s, a, made, value, GAMMA, starts))
    found, u = jax.jit(inner)(s, a)
    at_starts = jax.vmap(
        lambda s, a: robust.per_model_backups(env, s, a, made.at_unit(starts), value, GAMMA)
    )(s, a)
    reward = 1.0  # no reset state terminates in one step: the backup is 1 + gamma V
    assert np.all(at_starts.min(axis=1) >= reward + GAMMA * 100 * 0.08 - 1e-3)
    np.testing.assert_allclose(found, reward, atol=0.01)  # the bowl's bottom, V ~ 0
    np.testing.assert_allclose(u, np.broadcast_to(bottom, u.shape), atol=0.01)


@pytest.mark.parametrize("name", ["CartPole", "Acrobot"])
def test_a_point_box_is_the_one_model_sets_min(name):
    env = envs.make(name)
    nominal = env.default_params
    field, x = {"CartPole": ("length", 2.0), "Acrobot": ("link_mass_1", 3.0)}[name]
    model = nominal.replace(**{field: x})

    class Point:
        """A box of one model (low = high, which a Box refuses): box_inner_min needs only
        ``at_unit``."""

        def at_unit(self, u):
            return jax.tree.map(
                lambda leaf: jnp.broadcast_to(leaf, (*u.shape[:-1], *leaf.shape)), model
            )

    value = random_mlp(env)
    one_model = sets.from_values(nominal, **{field: [x]}).params
    s, a, _ = transitions(env, nominal, False)
    starts = robust.box_starts(1)
    box = jax.vmap(lambda s, a: robust.box_inner_min(env, s, a, Point(), value, GAMMA, starts)[0])
    finite = jax.vmap(lambda s, a: robust.robust_target(env, s, a, one_model, value, GAMMA, "min"))
    # equal but for float32 rounding: XLA fuses the two graphs' arithmetic differently
    np.testing.assert_allclose(jax.jit(box)(s, a), jax.jit(finite)(s, a), rtol=1e-6, atol=1e-7)


def test_starts_hold_the_vertices_the_centre_and_seeded_points():
    starts = robust.box_starts(2, random_starts=3, seed=5)
    assert starts.shape == (4 + 1 + 3, 2)
    np.testing.assert_array_equal(starts[:4], [[0, 0], [0, 1], [1, 0], [1, 1]])
    np.testing.assert_array_equal(starts[4], [0.5, 0.5])
    # the seeded points are numpy's default_rng(seed) draws, so a saved run's held points
    # (envs.boxes.held_points) are rebuilt on any machine
    drawn = np.random.default_rng(5).uniform(size=(3, 2))
    np.testing.assert_array_equal(starts[5:], drawn.astype(np.float32))
    assert not np.array_equal(starts, robust.box_starts(2, random_starts=3, seed=6))
    many = robust.box_starts(6, random_starts=0, max_vertices=10)  # 64 vertices, capped
    assert many.shape == (11, 6)
    assert len({tuple(v) for v in many[:10]}) == 10 and set(many[:10].ravel()) <= {0.0, 1.0}


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        (dict(num_fields=0), "num_fields"),
        (dict(num_fields=1, random_starts=-1), "random_starts"),
        (dict(num_fields=1, max_vertices=0), "max_vertices"),
    ],
)
def test_bad_start_counts_are_refused_by_name(kwargs, word):
    with pytest.raises(ValueError, match=word):
        robust.box_starts(**kwargs)
