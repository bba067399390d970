"""robust-options: robust reinforcement learning with options, in JAX.

A transition model is a pytree of physical parameters and dynamics are pure functions of
(state, action, params), so the worst case over an uncertainty set is a ``vmap`` and a
``min`` (Mankowitz, Mann, Bacon, Precup and Mannor, "Learning Robust Options", AAAI 2018).
"""

__version__ = "0.1.0"
