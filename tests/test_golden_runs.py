"""Behaviour is unchanged by refactors: every ``--algo``'s short fixed-seed run gives the
numbers recorded in ``tests/data/golden_runs.json`` for this machine
(``python tests/golden_runs.py``)."""

import numpy as np
import pytest
from golden_runs import MACHINE_KEY, ORIGINAL, fingerprint, load_records, machine, record_of

RECORDS = load_records()
GOLDEN = record_of(RECORDS, machine())


@pytest.mark.parametrize("algo", ORIGINAL)
def test_short_run_matches_the_recorded_one(algo):
    if GOLDEN is None:
        seen = [r[MACHINE_KEY] for r in RECORDS]
        pytest.skip(f"recorded on {seen}, this is {machine()}: the bits differ")
    got, want = fingerprint(algo), GOLDEN[algo]
    assert sorted(got) == sorted(want), "the metrics reported changed"
    for name in want:
        np.testing.assert_array_equal(
            np.asarray(got[name], np.float64), np.asarray(want[name], np.float64), err_msg=name
        )
