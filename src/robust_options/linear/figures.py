"""The learned option partition over ``(theta, theta_dot)``, like the paper's Figure 1b.

Each point of the plane (with ``x = x_dot = 0``) is coloured by the probability that the
ASAP policy pushes right, ``pi(right | x) = sum_i p_beta(i | x) xi_i(right)``: red where
the executing option pushes right, blue where it pushes left. The option hyperplanes
``psi(x)^T beta_k = 0`` are drawn as black lines.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt
import numpy as np

from robust_options.linear import policies
from robust_options.linear.features import CARTPOLE_HIGHS, partition_features


def push_right_probability(
    policy: policies.AsapParams,
    theta: np.ndarray,
    theta_dot: np.ndarray,
    scale: tuple[float, ...] = CARTPOLE_HIGHS,
) -> np.ndarray:
    """``pi(right | x)`` on the grid ``theta x theta_dot`` (``x = x_dot = 0``), rows = theta_dot."""
    t, td = np.meshgrid(theta, theta_dot)
    states = jnp.stack([jnp.zeros(t.size), jnp.zeros(t.size), t.ravel(), td.ravel()], axis=1)

    def right(s: jax.Array) -> jax.Array:
        return policies.action_probs(policy, partition_features(s, scale))[1]

    return np.asarray(jax.vmap(right)(states.astype(jnp.float32))).reshape(t.shape)


def partition_plot(
    params: list[policies.AsapParams],
    titles: list[str],
    out_png: str | os.PathLike,
    scale: tuple[float, ...] = CARTPOLE_HIGHS,
    resolution: int = 201,
) -> None:
    """One panel per policy: ``pi(right | x)`` over ``(theta, theta_dot)`` and its hyperplanes."""
    theta = np.linspace(-CARTPOLE_HIGHS[2], CARTPOLE_HIGHS[2], resolution)
    theta_dot = np.linspace(-CARTPOLE_HIGHS[3], CARTPOLE_HIGHS[3], resolution)
    fig, axes = plt.subplots(
        1, len(params), figsize=(4 * len(params) + 1, 3.6), squeeze=False, layout="constrained"
    )
    for ax, policy, title in zip(axes[0], params, titles, strict=True):
        prob = push_right_probability(policy, theta, theta_dot, scale)
        extent = (theta[0], theta[-1], theta_dot[0], theta_dot[-1])
        image = ax.imshow(
            prob, origin="lower", extent=extent, aspect="auto", cmap="bwr", vmin=0.0, vmax=1.0
        )
        beta = np.asarray(policy.beta)
        for b in beta:  # b . [0, 0, theta / s2, theta_dot / s3, 1] = 0, solved for theta_dot
            if b[3] != 0:
                ax.plot(theta, -(b[2] * theta / scale[2] + b[4]) / b[3] * scale[3], "k-", lw=1.5)
        ax.set_ylim(theta_dot[0], theta_dot[-1])
        ax.set_xlabel(r"$\theta$ [rad]")
        ax.set_ylabel(r"$\dot\theta$ [rad/s]")
        ax.set_title(title, fontsize=9)
    fig.colorbar(image, ax=axes[0].tolist(), label="P(push right)")
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
