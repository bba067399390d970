"""The deep family: DQN, Option-DQN and Robust Option-DQN (RO-DQN), one code path.

The paper's deep experiment (section "Non-linear ROPI: RO-DQN") trains one network on two
tasks, CartPole and Acrobot, acting in each task's nominal model. ``algo`` picks the
switches (:data:`~robust_options.qlearning.switches.Q_ALGORITHMS`):

============  ============  ================  ===========================
algo          option heads  target            acting models
============  ============  ================  ===========================
dqn           no (1 head)   nominal           nominal (the misspecified agent)
odqn          yes           nominal           nominal
rodqn         yes           robust (min)      nominal (the paper's RO-DQN)
soft-robust   yes           mean over models  nominal
dr            yes           nominal           drawn from the set (or box) each episode
dr-worst      yes           nominal           often the set's worst recent model
oracle        yes           nominal           one fixed model of the set
============  ============  ================  ===========================

and the further robust variants (CVaR, contamination and double-estimator targets, the
episode-static ``static-robust``, ``static-robust-dr`` and ``static-robust-worst``,
``odqn-adversary``, and ``universal``, the privileged reference of regret, told the model
it acts in) listed in
:data:`~robust_options.qlearning.switches.Q_ALGORITHMS`.

The modules, in reading order:

* :mod:`~robust_options.qlearning.switches`: the algorithms by name, each a :class:`QSwitches`;
* :mod:`~robust_options.qlearning.config`: :class:`DQNConfig` (traced fields marked once) and
  :mod:`~robust_options.qlearning.hyperparams`: the traced ones as arrays;
* :mod:`~robust_options.qlearning.network`: the Q-network, a shared trunk and option heads;
* :mod:`~robust_options.qlearning.agent`: :class:`Agent`, what one config fixes (tasks, sets,
  network inputs, Q-values, acting);
* :mod:`~robust_options.qlearning.targets`: the nominal and robust TD targets, free functions
  over :mod:`robust_options.robust`; :mod:`~robust_options.qlearning.update`: the loss and the
  gradient step;
* :mod:`~robust_options.qlearning.replay`, :mod:`~robust_options.qlearning.state`: the replay buffer
  and the runner state;
* :mod:`~robust_options.qlearning.acting`, :mod:`~robust_options.qlearning.schedule`,
  :mod:`~robust_options.qlearning.dqn`: acting, which tasks act, and the chunked run
  (``init`` / ``run_chunk`` / ``train``);
* :mod:`~robust_options.qlearning.family`: the :class:`~robust_options.algorithm.Family` that
  ``train.py`` drives; :mod:`~robust_options.search`: hyperparameter search.
"""

from __future__ import annotations

from collections.abc import Sequence

from robust_options import envs
from robust_options.config import require
from robust_options.envs.sets import UncertaintySet
from robust_options.qlearning.agent import Agent
from robust_options.qlearning.config import TRACED, DQNConfig, Hyperparams
from robust_options.qlearning.dqn import DQN
from robust_options.qlearning.network import QNetwork
from robust_options.qlearning.replay import Transition
from robust_options.qlearning.state import RunnerState
from robust_options.qlearning.switches import Q_ALGORITHMS, QSwitches
from robust_options.qlearning.update import learning_rate

__all__ = [
    "DQN",
    "Q_ALGORITHMS",
    "TRACED",
    "Agent",
    "DQNConfig",
    "Hyperparams",
    "QSwitches",
    "RunnerState",
    "Transition",
    "learning_rate",
    "make_dqn",
]


def make_dqn(
    config: DQNConfig, uncertainty_sets: Sequence[UncertaintySet], axis_name: str | None = None
) -> DQN:
    """The training functions of ``config`` against ``uncertainty_sets``.

    Args:
      config: the hyperparameters.
      uncertainty_sets: one per task, in ``config.tasks`` order (e.g.
        ``config.uncertainty_sets()``, the paper's). Each set's ``nominal`` is the model
        the agent acts in, so a set built on a custom nominal (say, a shorter time limit)
        changes the training environment too.
    """
    sets = tuple(uncertainty_sets)
    task_envs = tuple(envs.make(t) for t in config.tasks)
    require(len(sets) == len(task_envs), "uncertainty_sets", sets, "one set per task")
    for env, u in zip(task_envs, sets, strict=True):
        require(
            isinstance(u, UncertaintySet) and isinstance(u.nominal, env.params_type),
            "uncertainty_sets",
            u,
            f"a set of {env.params_type.__name__} for task {env.name}",
        )
    if config.switches.nature == "fixed":
        for task, u in zip(config.tasks, sets, strict=True):
            require(
                config.acting_model < len(u),
                "acting_model",
                config.acting_model,
                f"an index into {task}'s set of {len(u)} models",
            )
    if config.bounded_targets:
        for task in config.tasks:
            require(
                task in envs.TASKS,
                "bounded_targets",
                True,
                f"used with tasks that have a TaskSpec ({task!r} has none)",
            )
    actions = {env.num_actions(u.nominal) for env, u in zip(task_envs, sets, strict=True)}
    require(len(actions) == 1, "tasks", config.tasks, "tasks with equal numbers of actions")
    network = QNetwork(
        num_actions=actions.pop(),
        num_heads=len(task_envs) if config.switches.option_heads else 1,
        hidden_size=config.hidden_size,
        dueling=config.dueling,
    )
    return DQN(Agent(config, task_envs, sets, network), axis_name)
