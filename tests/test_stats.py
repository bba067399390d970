"""stats: the IQM, its percentile-bootstrap interval and CVaR, by hand and against rliable.

rliable (Agarwal et al. 2021) is the field's reference for the IQM and its bootstrap
interval: ``metrics.aggregate_iqm`` is scipy's 25% ``trim_mean`` over runs x tasks, and
``library.get_interval_estimates`` resamples runs with the global numpy RNG (arch's
``IIDBootstrap`` underneath) and takes ``np.percentile`` of the statistic's values.
"""

import chex
import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics

from robust_options import stats


def scores(n: int, seed: int) -> np.ndarray:
    """Skewed returns with a few diverged seeds: where an IQM and a mean disagree."""
    rng = np.random.default_rng(seed)
    x = rng.gamma(2.0, 50.0, size=n)
    diverged = rng.random(n) < 0.15
    x[diverged] = rng.uniform(-500.0, -100.0, size=diverged.sum())
    return x


# ---- IQM ---------------------------------------------------------------------------------


def test_iqm_by_hand():
    assert stats.iqm([1, 2, 3, 4, 100, -100, 5, 6]) == pytest.approx(np.mean([2, 3, 4, 5]))
    assert stats.iqm([10, 1, 4, 7, 100]) == pytest.approx(7.0)  # n=5: one trimmed each side
    assert stats.iqm([3, 1, 2]) == pytest.approx(2.0)  # n=3: nothing trimmed
    with pytest.raises(ValueError, match="empty"):
        stats.iqm([])


@pytest.mark.parametrize("n", [*range(1, 13), 20, 25, 31, 100])
def test_iqm_equals_rliables_at_every_sample_size(n):
    x = scores(n, seed=n)
    np.testing.assert_allclose(stats.iqm(x), metrics.aggregate_iqm(x[:, None]), rtol=1e-12)


def test_iqm_of_a_runs_by_tasks_matrix_equals_rliables():
    x = scores(7 * 3, seed=0).reshape(7, 3)  # rliable pools every (run, task) score
    np.testing.assert_allclose(stats.iqm(x), metrics.aggregate_iqm(x), rtol=1e-12)


# ---- bootstrap interval ------------------------------------------------------------------


@pytest.mark.parametrize("statistic", [np.mean, stats.iqm])  # the IQM of 3 is their mean
def test_bootstrap_interval_is_the_enumerated_percentile_interval(statistic):
    """x = [0, 1, 2]: a resample's sum s of 3 draws has P(s) = [1, 3, 6, 7, 6, 3, 1] / 27.

    95%: P(s = 0) = 1/27 > 2.5% and P(s <= 5) = 26/27 < 97.5%, so the interval is [0, 2].
    90%: P(s = 0) < 5% <= P(s <= 1) = 4/27 and P(s <= 4) = 23/27 < 95% <= 26/27: [1/3, 5/3].
    """
    x = np.array([2.0, 0.0, 1.0])
    ci_95 = stats.bootstrap_ci(x, statistic, resamples=20_000)
    ci_90 = stats.bootstrap_ci(x, statistic, confidence=0.9, resamples=20_000)
    chex.assert_trees_all_close(ci_95, (0.0, 2.0), atol=1e-12)
    chex.assert_trees_all_close(ci_90, (1 / 3, 5 / 3), atol=1e-12)


def test_bootstrap_interval_reproduces_its_fixed_seed_resample_by_hand():
    """Resample indices from ``default_rng(seed)``; linear-interpolated order statistics."""
    x = scores(12, seed=3)
    resamples, seed = 500, 7
    idx = np.random.default_rng(seed).integers(0, len(x), size=(resamples, len(x)))
    values = np.sort([stats.iqm(x[i]) for i in idx])
    chex.assert_shape(values, (resamples,))
    # numpy's default quantile: position (B - 1) q, interpolated between its neighbours
    lo_pos, hi_pos = 499 * 0.025, 499 * 0.975  # 12.475 and 486.525
    lo = values[12] + (lo_pos - 12) * (values[13] - values[12])
    hi = values[486] + (hi_pos - 486) * (values[487] - values[486])
    ours = stats.bootstrap_ci(x, resamples=resamples, seed=seed)
    chex.assert_trees_all_close(ours, (lo, hi), rtol=1e-12)
    assert ours != stats.bootstrap_ci(x, resamples=resamples, seed=seed + 1)


def rliable_interval(x: np.ndarray, reps: int, seed: int, confidence: float = 0.95):
    """rliable's percentile interval of the IQM over the runs of one task (x: runs)."""
    state = np.random.get_state()  # rliable draws from the global RNG; leave it as found
    np.random.seed(seed)
    try:
        point, interval = rly.get_interval_estimates(
            {"agent": x[:, None]},
            lambda s: np.array([metrics.aggregate_iqm(s)]),
            reps=reps,
            confidence_interval_size=confidence,
        )
    finally:
        np.random.set_state(state)
    chex.assert_shape(interval["agent"], (2, 1))  # lower and upper bound, one statistic
    return float(point["agent"][0]), tuple(float(v) for v in interval["agent"][:, 0])


@pytest.mark.parametrize("n", [10, 25])
def test_bootstrap_interval_matches_rliables_on_the_same_scores(n):
    """Independent resamples: the endpoints agree to Monte Carlo error (up to about 3% of
    the width at these resample counts, over other seeds), inside 8% of it; our 90%
    interval is at least 13% of the width away from rliable's 95% one, so it would fail."""
    x = scores(n, seed=10 + n)
    point, theirs = rliable_interval(x, reps=10_000, seed=0)
    ours = stats.bootstrap_ci(x, resamples=20_000)
    assert point == pytest.approx(stats.iqm(x), rel=1e-12)
    width = theirs[1] - theirs[0]
    assert width > 0
    chex.assert_trees_all_close(ours, theirs, atol=0.08 * width, rtol=0.0)
    narrower = stats.bootstrap_ci(x, confidence=0.9, resamples=20_000)
    assert max(abs(np.subtract(narrower, theirs))) > 0.08 * width  # the check can fail
    _, theirs_90 = rliable_interval(x, reps=10_000, seed=1, confidence=0.9)
    chex.assert_trees_all_close(narrower, theirs_90, atol=0.08 * width, rtol=0.0)


# ---- CVaR --------------------------------------------------------------------------------

# 25 returns: the five worst are 5, 10, 30, 60, 90 (listed out of order on purpose).
RETURNS_25 = np.array(
    [
        *[200, 150, 200, 30, 200, 120, 200, 200, 5, 200, 190, 200, 90],
        *[200, 180, 200, 10, 200, 170, 200, 60, 200, 200, 200, 200],
    ],
    dtype=np.float64,
)


def test_cvar_is_the_mean_of_the_worst_returns_by_hand():
    chex.assert_shape(RETURNS_25, (25,))
    # ceil(0.1 * 25) = 3 worst returns; neither the min (5) nor the mean would pass
    assert stats.cvar(RETURNS_25, 0.1) == pytest.approx((5 + 10 + 30) / 3)
    assert stats.cvar(RETURNS_25, 0.2) == pytest.approx((5 + 10 + 30 + 60 + 90) / 5)
    assert stats.cvar(RETURNS_25, 0.01) == 5.0  # at least one return
    assert stats.cvar(RETURNS_25, 1.0) == pytest.approx(RETURNS_25.mean())
    # a (seeds, settings, episodes) array is pooled: 24 returns, ceil(2.4) = 3 worst
    grid = RETURNS_25[1:].reshape(2, 3, 4)
    assert stats.cvar(grid, 0.1) == pytest.approx((5 + 10 + 30) / 3)
    assert stats.cvar(grid[::-1, ::-1], 0.1) == stats.cvar(grid, 0.1)  # order is irrelevant
