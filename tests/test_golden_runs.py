"""Behaviour is unchanged by refactors: every ``--algo``'s short fixed-seed run gives the
numbers recorded in ``tests/data/golden_runs.json`` (``python tests/golden_runs.py``): bit for
bit on a machine like a recorded one, and to float32 rounding on another CPU, whose XLA may
sum in another order (a refactor that changes behaviour moves these numbers by far more)."""

import functools
import os

import jax
import numpy as np
import pytest
from golden_runs import (
    AUDIT,
    DEFAULT,
    MACHINE_KEY,
    RUNS,
    fingerprint,
    load_records,
    machine,
    records_like,
)

RECORDS = load_records()
# Two CPUs alike in every field of machine() have still summed differently (ROPI's
# gradient norms, 3e-6 relative): either's bits will do where both are alike to this one.
ALIKE = records_like(RECORDS, machine())
ACROSS_CPUS = dict(rtol=1e-5, atol=1e-7)


def differences(got: dict, want: dict, **tolerance) -> list[str]:
    """The metrics of ``got`` that differ from ``want`` (bit for bit without a tolerance)."""
    if sorted(got) != sorted(want):
        return [f"the metrics reported changed: {sorted(got)} vs {sorted(want)}"]
    # NaN is a value here (a mean over no episode yet), equal to itself.
    close = functools.partial(np.allclose if tolerance else np.array_equal, equal_nan=True)
    as_array = lambda x: np.asarray(x, np.float64)
    return [
        name for name in want if not close(as_array(got[name]), as_array(want[name]), **tolerance)
    ]


@pytest.fixture(autouse=True)
def optimised():
    """Compiles as the records were: optimised (conftest.py turns optimisation off)."""
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", before)


EVERY = os.environ.get("ROBUST_OPTIONS_GOLDEN") == "all"
OTHERS = pytest.mark.skipif(not EVERY, reason="set ROBUST_OPTIONS_GOLDEN=all to check every run")


@pytest.mark.parametrize(
    "algo", [a if a in DEFAULT else pytest.param(a, marks=OTHERS) for a in [*RUNS, AUDIT]]
)
def test_short_run_matches_the_recorded_one(algo):
    exact = [r for r in ALIKE if algo in r]
    recorded = exact or [r for r in RECORDS if algo in r]
    assert recorded, f"no record of {algo}: python tests/golden_runs.py {algo}"
    got = fingerprint(algo)
    tolerance = {} if exact else ACROSS_CPUS
    gaps = {str(r[MACHINE_KEY]): differences(got, r[algo], **tolerance) for r in recorded}
    assert any(not gap for gap in gaps.values()), f"{machine()} unlike every record: {gaps}"
