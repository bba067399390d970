"""Coarse binary features ``phi(x)`` for the linear critic, and partition features ``psi(x)``.

The paper's linear CartPole critic (section "Linear ROPI: ASAP") uses *coarse* binary
features with ``[1, 1, 8, 5]`` bins over ``(x, x_dot, theta, theta_dot)``: each dimension
is cut into equal-width bins over a stated range (values outside fall into the edge bin),
and ``phi(x)`` is the one-hot vector of the cell of the product grid, of length
``prod(bins)`` (40 for CartPole). Being one-hot, these features are a *state
aggregation*: the projected (robust) Bellman operator on them is a sup-norm contraction,
so RPVI on them always converges (see ``ropi.py``).

The ASAP partition hyperplanes act on ``psi(x) = [x / scale, 1]``: the state rescaled to
order one per dimension (for CartPole by the half-range the critic bins,
``CARTPOLE_HIGHS``), plus a bias so a hyperplane need not pass through the origin.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from robust_options.config import is_int, is_real, require

# CartPole's termination thresholds bound x and theta; the velocity ranges cover what a
# 200-step episode visits. With one bin, a dimension's range is irrelevant.
CARTPOLE_LOWS = (-2.4, -3.0, -12 * 2 * math.pi / 360, -2.0)
CARTPOLE_HIGHS = (2.4, 3.0, 12 * 2 * math.pi / 360, 2.0)


@dataclasses.dataclass(frozen=True)
class CoarseFeatures:
    """Equal-width bins per state dimension, one-hot over the product grid.

    Attributes:
      bins: number of bins per dimension (the paper: ``(1, 1, 8, 5)``).
      bin_lows, bin_highs: the range binned in each dimension; values outside it are
        clipped into the first or last bin.
    """

    bins: tuple[int, ...] = (1, 1, 8, 5)
    bin_lows: tuple[float, ...] = CARTPOLE_LOWS
    bin_highs: tuple[float, ...] = CARTPOLE_HIGHS

    def __post_init__(self) -> None:
        n = len(self.bins)
        require(n > 0, "bins", self.bins, "a non-empty tuple")
        require(all(is_int(b) and b >= 1 for b in self.bins), "bins", self.bins, "integers >= 1")
        require(len(self.bin_lows) == n, "bin_lows", self.bin_lows, f"of length len(bins) = {n}")
        require(len(self.bin_highs) == n, "bin_highs", self.bin_highs, f"of length len(bins) = {n}")
        pairs = zip(self.bin_lows, self.bin_highs, strict=True)
        ordered = all(is_real(lo) and is_real(hi) and lo < hi for lo, hi in pairs)
        require(ordered, "bin_highs", self.bin_highs, f"finite and > bin_lows = {self.bin_lows}")

    @property
    def size(self) -> int:
        """Number of features, ``prod(bins)``."""
        return math.prod(self.bins)

    def index(self, x: jax.Array) -> jax.Array:
        """Index of the grid cell containing ``x`` (row-major over dimensions)."""
        lows, highs = jnp.asarray(self.bin_lows), jnp.asarray(self.bin_highs)
        bins = jnp.asarray(self.bins)
        unit = (x - lows) / (highs - lows)
        per_dim = jnp.clip(jnp.floor(unit * bins), 0, bins - 1).astype(jnp.int32)
        return jnp.ravel_multi_index(tuple(per_dim), self.bins, mode="clip")

    def __call__(self, x: jax.Array) -> jax.Array:
        """``phi(x)``: the one-hot vector of the cell of ``x`` (float32, length ``size``)."""
        return jax.nn.one_hot(self.index(x), self.size, dtype=jnp.float32)


def partition_features(x: jax.Array, scale: tuple[float, ...] = CARTPOLE_HIGHS) -> jax.Array:
    """``psi(x) = [x / scale, 1]``, the input of ASAP's option hyperplanes."""
    return jnp.concatenate([x / jnp.asarray(scale, x.dtype), jnp.ones((1,), x.dtype)])
