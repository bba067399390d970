"""Task specs: the paper's numbers, and every reader of them agreeing with the specs."""

import numpy as np
import pytest

from robust_options import envs, sweep
from robust_options.envs import sets, tasks
from robust_options.search import ranking

# The paper's (Mankowitz et al. 2018) numbers, written out independently of the specs.
PAPER = {
    "CartPole": dict(
        params_type=envs.CartPoleParams,
        field="length",
        unit="m",
        range=(0.5, 5.0),
        grid=[0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0],
        solved=195.0,
        reward_per_step=1.0,
        nominal=0.5,
        distribution=tasks.TruncatedNormal(2.75, 1.125, 0.5, 5.0),
    ),
    "Acrobot": dict(
        params_type=envs.AcrobotParams,
        field="link_mass_1",
        unit="kg",
        range=(1.0, 5.0),
        grid=[1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5],
        solved=-100.0,
        reward_per_step=-1.0,
        nominal=1.0,
        distribution=tasks.TruncatedNormal(3.0, 1.0, 1.0, 5.0),
    ),
}


def test_the_registry_holds_one_spec_per_environment_next_to_its_params():
    assert set(envs.TASKS) == set(envs.REGISTRY) == {*PAPER, "Pendulum"}
    assert envs.TASKS["CartPole"] is envs.cartpole.TASK
    assert envs.TASKS["Pendulum"] is envs.pendulum.TASK
    assert envs.TASKS["Acrobot"] is envs.acrobot.TASK
    for name, spec in envs.TASKS.items():
        assert spec.name == name and envs.make(name).params_type is spec.params_type


@pytest.mark.parametrize("name", sorted(PAPER))
def test_each_spec_holds_the_papers_numbers(name):
    spec, paper = envs.TASKS[name], PAPER[name]
    for key in ("params_type", "field", "unit", "range", "solved", "reward_per_step"):
        assert getattr(spec, key) == paper[key], key
    assert spec.grid == tuple(paper["grid"])
    assert spec.nominal == paper["nominal"] == float(getattr(spec.params_type(), spec.field))
    assert spec.distribution == paper["distribution"]
    assert spec.axis_label == f"{paper['field']} [{paper['unit']}]"
    assert spec.return_range(200) == tuple(sorted((0.0, 200.0 * paper["reward_per_step"])))


@pytest.mark.parametrize("name", sorted(PAPER))
@pytest.mark.parametrize(("seed", "num_models"), [(0, 5), (3, 2)])
def test_the_specs_set_is_paper_set(name, seed, num_models):
    paper = PAPER[name]
    nominal = paper["params_type"]()
    sampled = sets.sample(nominal, {paper["field"]: paper["distribution"]}, num_models, seed)
    expected = [paper["nominal"], *sampled.values[paper["field"]]]
    got = sets.paper_set(name, seed, num_models)
    assert list(got.values) == [paper["field"]]
    np.testing.assert_array_equal(got.values[paper["field"]], expected)
    assert got.nominal == nominal
    without = sets.paper_set(name, seed, num_models, include_nominal=False)
    assert without.to_dict() == sampled.to_dict()


def test_the_sweeps_and_the_search_read_the_specs():
    for name, paper in PAPER.items():
        assert list(sweep.paper_grid(name)) == [paper["field"]]
        np.testing.assert_array_equal(sweep.paper_grid(name)[paper["field"]], paper["grid"])
        assert envs.TASKS[name].solved == paper["solved"]
        assert ranking.REWARD_PER_STEP[name] == paper["reward_per_step"]
    assert ranking.return_range("CartPole", 200) == (0.0, 200.0)
    assert ranking.return_range("Acrobot", 500) == (-500.0, 0.0)


def test_a_spec_refuses_a_field_its_params_lack_or_a_distribution_off_its_range():
    good = dict(name="CartPole", params_type=envs.CartPoleParams, field="length", unit="m",
                range=(0.5, 5.0), distribution=tasks.Uniform(0.5, 5.0),
                grid=tasks.linspace(0.5, 5.0, 3), solved=195.0, reward_per_step=1.0)  # fmt: skip
    assert tasks.TaskSpec(**good).grid == (0.5, 2.75, 5.0)
    with pytest.raises(ValueError, match="no field 'lenght'"):
        tasks.TaskSpec(**{**good, "field": "lenght"})
    with pytest.raises(ValueError, match="does not span"):
        tasks.TaskSpec(**{**good, "distribution": tasks.Uniform(0.5, 4.0)})
