"""Summary statistics of robustness sweeps (host-side numpy).

The interquartile mean with a percentile-bootstrap confidence interval over seeds follows
Agarwal et al. (2021), "Deep RL at the edge of the statistical precipice" (rliable).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def iqm(x: np.ndarray) -> float:
    """Mean of the middle 50% of ``x`` (the 25%-trimmed mean, as rliable)."""
    x = np.sort(np.asarray(x, np.float64).ravel())
    n = len(x)
    if n == 0:
        raise ValueError("iqm of an empty array")
    lo, hi = int(np.floor(0.25 * n)), int(np.ceil(0.75 * n))
    return float(x[lo:hi].mean())


def bootstrap_ci(
    x: np.ndarray,
    statistic: Callable[[np.ndarray], float] = iqm,
    *,
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of ``statistic`` over the entries of ``x``."""
    x = np.asarray(x, np.float64).ravel()
    rng = np.random.default_rng(seed)
    draws = rng.choice(x, size=(resamples, len(x)), replace=True)
    values = np.array([statistic(d) for d in draws])
    alpha = (1 - confidence) / 2
    return float(np.quantile(values, alpha)), float(np.quantile(values, 1 - alpha))


def cvar(x: np.ndarray, fraction: float = 0.1) -> float:
    """Conditional value at risk: the mean of the worst ``fraction`` of ``x`` (at least one)."""
    x = np.sort(np.asarray(x, np.float64).ravel())
    k = max(1, int(np.ceil(fraction * len(x))))
    return float(x[:k].mean())
