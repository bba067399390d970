"""Per-model oracles at a box's points, and a reference run's fraction of them."""

import json

import jax
import numpy as np
import pytest

from experiments import oracle, reference_check
from robust_options import algorithms, envs
from robust_options.envs.sets import from_values
from robust_options.evaluate import evaluate_grid

BOX = reference_check.SMOKE_BOX


def test_the_oracle_points_are_the_centre_the_corners_and_those_given():
    task, points = oracle.box_points(BOX, ["length=1,masspole=0.2"])
    assert task == "CartPole" and len(points) == 1 + 4 + 1
    values = np.stack([points.values["length"], points.values["masspole"]], axis=1)
    np.testing.assert_allclose(values[0], [2.75, 0.275])
    corners = {tuple(v) for v in values[1:5].round(6)}
    assert corners == {(0.5, 0.05), (0.5, 0.5), (5.0, 0.05), (5.0, 0.5)}
    np.testing.assert_allclose(values[5], [1.0, 0.2])
    with pytest.raises(SystemExit, match="outside the box"):
        oracle.box_points(BOX, ["length=6,masspole=0.2"])
    with pytest.raises(SystemExit, match="must give each of"):
        oracle.box_points(BOX, ["length=1"])


def test_the_fraction_is_the_reference_over_the_oracle_above_the_floor(tmp_path):
    run, table = reference_check.smoke_inputs(str(tmp_path))  # a tiny universal run
    out = tmp_path / "check.json"
    argv = [run, table, "--out", str(out)]
    assert reference_check.main(argv) == 0
    rows = json.loads(out.read_text())["rows"]
    algorithm, state, _ = algorithms.restore(run)
    env = envs.make("CartPole")
    grid = from_values(env.default_params, length=[2.75, 5.0], masspole=[0.275, 0.5]).params
    for seed in range(2):
        policy = algorithm.policy(jax.tree.map(lambda x, s=seed: x[s], state), 0)
        got = np.asarray(evaluate_grid(env, policy, grid, jax.random.key(0), 2)[0]).mean(1)
        for i, oracle_mean in enumerate([50.0, 120.0]):  # CartPole's floor is 0
            assert rows[i]["reference"][seed] == pytest.approx(got[i], abs=0.01)
            assert rows[i]["fraction"][seed] == pytest.approx(got[i] / oracle_mean, abs=1e-3)
    with pytest.raises(SystemExit, match="exists"):
        reference_check.main(argv)  # nothing a user saved is overwritten
