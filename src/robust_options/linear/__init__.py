"""Linear ROPI: coarse features, the ASAP option policy, online (robust) actor-critic, batch ROPI.

The paper's linear experiment (section "Linear ROPI: ASAP") and its Algorithm 1:

* :mod:`~robust_options.linear.features`: coarse binary critic features, ASAP's ``psi``;
* :mod:`~robust_options.linear.policies`: the ASAP policy (``K = 0``: the limited policy);
* :mod:`~robust_options.linear.actor_critic`: the three online agents (misspecified,
  ASAP, robust ASAP), one code path;
* :mod:`~robust_options.linear.ropi`: batch ROPI, RPVI to its fixed point and the robust
  policy gradient with compatible features;
* :mod:`~robust_options.linear.rollout`: acting in the nominal model, the algorithm's shape;
* :mod:`~robust_options.linear.model_set`: the set of models the robust backups use, from
  the config (the deep agents' set flags and spec grammar);
* :mod:`~robust_options.linear.family`: the agents as families of the registry;
* :mod:`~robust_options.linear.figures`: the learned partition (the paper's Figure 1b).

``benchmarks/linear_cartpole.py`` reproduces the paper's linear CartPole result with
them; ``benchmarks/linear_step.py`` measures the cost of the robust TD error.

Each algorithm has a frozen config and a builder, ``make_actor_critic`` or ``make_ropi``
``(config, uncertainty_set, env=None)``, returning an
:class:`~robust_options.algorithm.Algorithm`.
"""
