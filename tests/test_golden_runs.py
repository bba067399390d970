"""Behaviour is unchanged by refactors: every ``--algo``'s short fixed-seed run gives the
numbers recorded in ``tests/data/golden_runs.json`` (``python tests/golden_runs.py``)."""

import json

import numpy as np
import pytest
from golden_runs import MACHINE_KEY, ORIGINAL, PATH, fingerprint, machine

with open(PATH) as f:
    GOLDEN = json.load(f)


@pytest.mark.parametrize("algo", ORIGINAL)
def test_short_run_matches_the_recorded_one(algo):
    if GOLDEN[MACHINE_KEY] != machine():
        pytest.skip(f"recorded on {GOLDEN[MACHINE_KEY]}, this is {machine()}: the bits differ")
    got, want = fingerprint(algo), GOLDEN[algo]
    assert sorted(got) == sorted(want), "the metrics reported changed"
    for name in want:
        np.testing.assert_array_equal(
            np.asarray(got[name], np.float64), np.asarray(want[name], np.float64), err_msg=name
        )
