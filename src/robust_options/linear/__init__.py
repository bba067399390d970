"""Linear ROPI: coarse features, the ASAP option policy, online (robust) actor-critic, batch ROPI.

The paper's linear experiment (section "Linear ROPI: ASAP") and its Algorithm 1:

* :mod:`~robust_options.linear.features`: coarse binary critic features, ASAP's ``psi``;
* :mod:`~robust_options.linear.policies`: the ASAP policy (``K = 0``: the limited policy);
* :mod:`~robust_options.linear.actor_critic`: the three online agents (misspecified,
  ASAP, robust ASAP), one code path;
* :mod:`~robust_options.linear.ropi`: batch ROPI, RPVI to its fixed point and the robust
  policy gradient with compatible features.

Each algorithm has a frozen config and ``make_train(config, env=..., uncertainty_set=...)``
returning a :class:`~robust_options.linear.rollout.Trainer`.
"""
