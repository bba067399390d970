"""Deep agents trained against a box (a continuous set): the robust min searched over it,
the episode-static agent's ``omega`` drawn from it, and a run that saves and reloads it."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of, random_batch, scaled_params, small_deep

import train
from robust_options import envs, qlearning, robust
from robust_options.config import prepare_overrides
from robust_options.envs import boxes as model_boxes
from robust_options.envs import sets as model_sets
from robust_options.envs.boxes import box_of
from robust_options.envs.boxes import held_points as box_points
from robust_options.qlearning import targets, update

BOX = "CartPole:length=0.5~5.0"


def targets_of(agent, batch, seed=0):
    """The TD targets of one CartPole batch at fixed scaled networks (online and target)."""
    online, target = scaled_params(agent, seed), scaled_params(agent, seed + 1)
    hp = agent.config.hyperparams()
    return np.asarray(
        jax.jit(lambda: targets.td_target(agent.agent, target, 0, batch, hp, online))()
    )


def test_a_box_spec_holds_its_vertices_centre_and_seeded_points():
    config = small_deep(algo="rodqn", uncertainty=(BOX,), box_samples=3, uncertainty_seed=7)
    (held,) = config.uncertainty_sets()
    made = box_of(held)
    assert made == model_boxes.box(envs.CartPoleParams(), length=(0.5, 5.0))
    unit = robust.box_starts(1, 3, seed=7)
    np.testing.assert_allclose(
        held.values["length"], 0.5 + 4.5 * unit[:, 0].astype(float), rtol=1e-12
    )
    assert held.values["length"][:3].tolist() == [0.5, 5.0, 2.75]  # vertices, centre
    assert box_of(model_sets.paper_set("CartPole")) is None


@pytest.mark.parametrize(
    "options",
    [{}, dict(nominal_reward_termination=True, double_dqn=True, bounded_targets=True)],
)
def test_a_point_box_gives_the_one_model_sets_update(options):
    # lows < highs in float64, one float32 value: a box of one model in the arithmetic
    c = dict(algo="rodqn", gamma=0.9, **options)
    boxed = agent_of(small_deep(**c, uncertainty=("CartPole:length=2.0~2.0000000001",)))
    nominal = boxed.agent.uncertainty[0].nominal
    finite = agent_of(small_deep(**c), [model_sets.from_values(nominal, length=[2.0])])
    batch = random_batch(boxed, jax.random.key(3), 16)
    # the box's backups are one network pass per transition, the set's one batched pass:
    # float32 sums in another order, equal to 1e-6 of the targets' scale
    y_box, y_set = targets_of(boxed, batch), targets_of(finite, batch)
    np.testing.assert_allclose(y_box, y_set, rtol=0, atol=1e-6 * np.abs(y_set).max())
    params, target = scaled_params(boxed, 0), scaled_params(boxed, 1)
    stacked = jax.tree.map(lambda x: x[None], batch)

    def updated(agent):
        opt_state = update.make_optimizer(agent.config, agent.config.hyperparams()).init(params)
        step = jax.jit(
            lambda: update.update(
                agent.agent, params, target, opt_state, stacked, agent.config.hyperparams()
            )
        )
        return step()[0]

    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a, b, atol=1e-6, rtol=0),
        updated(boxed),
        updated(finite),
    )


@pytest.mark.parametrize("observed", [False, True])
def test_box_targets_are_at_most_the_held_points_and_the_vertices(observed):
    config = small_deep(
        algo="rodqn", uncertainty=(BOX,), nominal_reward_termination=observed, gamma=0.9
    )
    boxed = agent_of(config)
    held = boxed.agent.uncertainty[0]
    as_finite = model_sets.from_values(held.nominal, length=held.values["length"])
    ((lo, hi),) = box_of(held).bounds.values()
    vertices = model_sets.from_values(held.nominal, length=[lo, hi])
    finite = lambda s: targets_of(
        agent_of(small_deep(**{**config.__dict__, "uncertainty": ()}), [s]), batch
    )
    batch = random_batch(boxed, jax.random.key(4), 32)
    y_box, y_points, y_vertices = targets_of(boxed, batch), finite(as_finite), finite(vertices)
    slack = 2e-6 * np.abs(y_points)  # one network pass per transition against a batched one
    assert np.all(y_box <= y_points + slack)
    assert np.all(y_points <= y_vertices)
    assert np.any(y_box < y_vertices - 1e-3)  # the search goes beyond the vertices


def test_the_static_agent_draws_omega_uniformly_from_the_box():
    agent = agent_of(small_deep(algo="static-robust", uncertainty=(BOX,), gamma=0.9))
    drawn = np.asarray(targets.drawn_models(agent.agent, 0, jax.random.key(0), 4096))
    assert drawn.shape == (4096, 1) and np.all((drawn >= 0) & (drawn <= 1))
    assert abs(drawn.mean() - 0.5) < 0.02 and abs(drawn.var() - 1 / 12) < 0.005
    assert len(np.unique(drawn)) > 4000  # continuous, not the held points
    chosen = targets.drawn_params(agent.agent, 0, jnp.asarray(drawn[:64]))
    np.testing.assert_allclose(chosen.length, 0.5 + 4.5 * drawn[:64, 0], rtol=1e-6)
    np.testing.assert_allclose(agent.agent.omega(0, chosen), drawn[:64], atol=1e-6)
    # the per-model target backs each transition up in its own drawn model
    batch = random_batch(agent, jax.random.key(5), 8)
    m = jnp.asarray(drawn[:8])
    online, target = scaled_params(agent, 0), scaled_params(agent, 1)
    got = jax.jit(
        lambda: targets.td_target(
            agent.agent, target, 0, batch, agent.config.hyperparams(), online, m
        )
    )()
    env = agent.agent.envs[0]
    for i in range(8):
        p = targets.drawn_params(agent.agent, 0, m[i : i + 1])
        p = jax.tree.map(lambda x: x[0], p)
        s_next = env.transition(batch.state[i], batch.action[i], p)
        done = env.is_terminal(s_next, p)
        obs = jnp.concatenate([agent.agent.observe(0, s_next, p), agent.agent.omega(0, p)])
        value = jnp.max(agent.agent.q_values(target, 0, obs))
        want = env.reward(s_next, done, p) + 0.9 * (1.0 - done) * value
        np.testing.assert_allclose(got[i], want, rtol=1e-5)


FLAGS = (
    "--tasks CartPole --max-steps 100 --chunk-steps 50 --buffer-size 128 --batch-size 8 "
    "--learning-starts 20 --exploration-steps 100 --hidden-size 16 --seeds 2 "
    "--eval-episodes 0 --box-steps 4"
)


@pytest.mark.parametrize("algo", ["rodqn", "static-robust"])
def test_a_short_box_run_trains_saves_and_reloads_its_box(algo, tmp_path):
    out = tmp_path / algo
    argv = [*FLAGS.split(), "--algo", algo, "--uncertainty", BOX, "--out", str(out)]
    assert train.main(argv) == 0
    path = out / "uncertainty" / "CartPole.json"
    saved = model_sets.load(path)
    assert box_of(saved) == model_boxes.box(envs.CartPoleParams(), length=(0.5, 5.0))
    # the saved set trains again as the same box, from the same points
    given = dict(algo=algo, tasks=("CartPole",), uncertainty=(f"CartPole={path}",))
    again = qlearning.DQNConfig(**prepare_overrides(given))  # reads the file
    (held,) = again.uncertainty_sets()
    assert json.loads(json.dumps(held.to_dict())) == json.loads(path.read_text())


@pytest.mark.parametrize(
    ("changes", "word"),
    [
        (dict(algo="odqn", uncertainty=(BOX,)), "uncertainty"),
        (dict(algo="soft-robust", uncertainty=(BOX,)), "uncertainty"),
        (dict(algo="odqn-adversary", uncertainty=(BOX,)), "uncertainty"),
        (dict(algo="rodqn", uncertainty=("CartPole:length=0~5",)), "length"),
        (dict(algo="rodqn", uncertainty=("CartPole:length=5~1",)), "length"),
        (dict(algo="rodqn", uncertainty=("CartPole:lenght=1~2",)), "lenght"),
        (dict(algo="rodqn", box_samples=-1), "box_samples"),
        (dict(algo="rodqn", box_steps=0), "box_steps"),
    ],
)
def test_bad_box_settings_are_refused_by_name(changes, word):
    with pytest.raises(ValueError, match=word):
        small_deep(**changes)


def test_a_box_held_as_points_round_trips_through_json(tmp_path):
    made = model_boxes.box(
        envs.AcrobotParams(), link_mass_1=(1.0, 5.0), link_com_pos_1=(0.25, 0.75)
    )
    held = box_points(made, 2, 0)
    assert len(held) == 4 + 1 + 2
    held.save(tmp_path / "set.json")
    assert box_of(model_sets.load(tmp_path / "set.json")) == made
