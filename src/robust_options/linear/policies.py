"""The ASAP option policy (Mankowitz, Mann and Mannor 2016) with closed-form ``grad log pi``.

With ``K`` option hyperplanes ``beta_k`` over partition features ``psi(x)``, option ``i``
(of ``2^K``, with bits ``b_k(i)``) is executed with the partition probability

    p_beta(i | x) = prod_k sigma(z_k)^{b_k(i)} (1 - sigma(z_k))^{1 - b_k(i)},
    z_k = psi(x)^T beta_k,

and each option's intra-option policy ``xi_i = softmax(chi_i)`` is the paper's *limited*
policy, a distribution over actions that ignores the state. The ASAP policy is the
mixture (the paper's Definition "ASAP Policy")

    pi(a | x) = sum_i p_beta(i | x) xi_i(a).

``K = 0`` gives one option with ``p = 1``: the limited, state-independent policy of the
paper's *misspecified* agent. So the three linear agents share this one policy class.

The score has a closed form in terms of the posterior over options given the action,
``r_i = p_beta(i | x) xi_i(a) / pi(a | x)``:

    d log pi / d chi_i  = r_i (e_a - xi_i),
    d log pi / d beta_k = (sum_i r_i b_k(i) - sigma(psi(x)^T beta_k)) psi(x),

which the actor-critic update and ROPI's compatible features ``grad log pi`` use
(tests check it against ``jax.grad``). Everything works in log space, so a nearly
deterministic policy neither underflows nor divides by zero.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class AsapParams:
    """Parameters of an ASAP policy.

    Attributes:
      beta: ``(K, psi_dim)`` option hyperplanes (``K = 0``: the limited policy).
      chi: ``(2^K, num_actions)`` logits of each option's intra-option policy.
    """

    beta: jax.Array
    chi: jax.Array


def init_params(
    key: jax.Array, num_hyperplanes: int, psi_dim: int, num_actions: int, scale: float
) -> AsapParams:
    """Random parameters with entries ``N(0, scale^2)``; distinct keys, distinct policies."""
    beta_key, chi_key = jax.random.split(key)
    beta = scale * jax.random.normal(beta_key, (num_hyperplanes, psi_dim))
    chi = scale * jax.random.normal(chi_key, (2**num_hyperplanes, num_actions))
    return AsapParams(beta=beta, chi=chi)


def option_bits(num_hyperplanes: int) -> jax.Array:
    """``b_k(i)``, bit ``k`` of option index ``i``: a ``(2^K, K)`` float array of 0s and 1s."""
    i = jnp.arange(2**num_hyperplanes)[:, None]
    return ((i >> jnp.arange(num_hyperplanes)[None, :]) & 1).astype(jnp.float32)


def log_partition_probs(beta: jax.Array, psi: jax.Array) -> jax.Array:
    """``log p_beta(i | x)`` for every option ``i`` (ASAP's partition; shape ``(2^K,)``)."""
    z = beta @ psi
    bits = option_bits(beta.shape[0])
    return bits @ jax.nn.log_sigmoid(z) + (1.0 - bits) @ jax.nn.log_sigmoid(-z)


def _log_joint(params: AsapParams, psi: jax.Array) -> jax.Array:
    """``log p_beta(i | x) + log xi_i(a)``, shape ``(2^K, num_actions)``."""
    log_p = log_partition_probs(params.beta, psi)
    return log_p[:, None] + jax.nn.log_softmax(params.chi, axis=-1)


def log_action_probs(params: AsapParams, psi: jax.Array) -> jax.Array:
    """``log pi(a | x)`` for every action: the log of the mixture over options."""
    return jax.nn.logsumexp(_log_joint(params, psi), axis=0)


def action_probs(params: AsapParams, psi: jax.Array) -> jax.Array:
    """``pi(. | x) = sum_i p_beta(i | x) xi_i(.)``."""
    return jnp.exp(log_action_probs(params, psi))


def grad_log_prob(params: AsapParams, psi: jax.Array, a: jax.Array) -> AsapParams:
    """``grad log pi(a | x)`` in closed form (module docstring), shaped like ``params``."""
    log_joint = _log_joint(params, psi)
    posterior = jax.nn.softmax(log_joint[:, a])  # r_i = p(i|x) xi_i(a) / pi(a|x)
    xi = jax.nn.softmax(params.chi, axis=-1)
    d_chi = posterior[:, None] * (jax.nn.one_hot(a, xi.shape[-1]) - xi)
    bits = option_bits(params.beta.shape[0])
    d_beta = (posterior @ bits - jax.nn.sigmoid(params.beta @ psi))[:, None] * psi[None, :]
    return AsapParams(beta=d_beta, chi=d_chi)


def sample_action(key: jax.Array, params: AsapParams, psi: jax.Array) -> jax.Array:
    """A draw from ``pi(. | x)`` (the policy the agent learns and is evaluated with)."""
    return jax.random.categorical(key, log_action_probs(params, psi))


def greedy_action(params: AsapParams, psi: jax.Array) -> jax.Array:
    """``argmax_a pi(a | x)``."""
    return jnp.argmax(log_action_probs(params, psi))
