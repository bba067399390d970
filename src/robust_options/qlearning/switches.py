"""The deep algorithms by name: which switches each turns on (one code path, switches).

DQN, Option-DQN, RO-DQN and their robust variants differ by option heads, the TD target
and the models acted in; every ``algo`` of :data:`Q_ALGORITHMS` is a :class:`QSwitches`.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, get_args

from robust_options.config import require

# How the TD target treats the uncertainty set: the stored outcome, a reduction of every
# model's backup (robust.REDUCTIONS), the double estimator, or one drawn model.
Target = Literal["nominal", "min", "mean", "cvar", "contamination", "double", "per-model"]
# Which model of the set the agent acts in.
Nature = Literal["nominal", "uniform", "worst", "fixed", "per-step"]
TARGETS: tuple[str, ...] = get_args(Target)
NATURES: tuple[str, ...] = get_args(Nature)
# The targets a box set trains: the min searches it, the per-model target draws from it.
BOX_TARGETS = ("min", "per-model")


@dataclasses.dataclass(frozen=True)
class QSwitches:
    """What distinguishes the algorithms.

    Attributes:
      option_heads: one head per task (Option-DQN) instead of one shared head (DQN).
      target: how the TD target treats the uncertainty set (:data:`Target`):
        ``"nominal"`` the stored transition; ``"min"`` (robust), ``"mean"`` (soft-robust),
        ``"cvar"`` and ``"contamination"`` reduce the backups of every model
        (:data:`robust_options.robust.REDUCTIONS`); ``"double"`` takes the backup of the
        model the online network finds worst (:func:`robust_options.robust.chosen_by`);
        ``"per-model"`` backs each transition up in one model drawn from the set, with no
        reduction (the episode-static agent).
      nature: which model of the uncertainty set the agent acts in (:data:`Nature`):
        ``"nominal"`` the nominal model, as the paper's agents do; ``"uniform"`` one drawn
        uniformly at every reset (domain randomisation); ``"worst"`` at every reset, with
        probability ``worst_model_rate`` the model with the lowest recent episode return,
        else a uniform draw (an episode-static adversary, after EPOpt, Rajeswaran et al.
        2017); ``"fixed"`` model ``acting_model`` in every episode (the per-setting
        oracle); ``"per-step"`` at every step the model minimising the agent's own backup
        (the robust min's choice, in the loop: an (s,a)-rectangular adversary). Over a
        box the uniform draws are uniform in the box itself, each environment's held in
        the runner state; the worst and fixed models are among its held points, and only
        episodes acted at a held point count toward their recent returns.
      model_input: the Q-network also takes the model's normalised params ``omega`` and
        acts greedily on ``min_omega Q(s, a, omega)`` over the set (episode-static).
      privileged: with ``model_input``, it acts on ``Q(s, a, omega)`` at the ``omega`` of
        the model it acts in, told that model in training and evaluation (privileged
        information: the universal reference of regret, not a deployable agent).
      defaults: config fields this algorithm sets when they are not given (``None``).
    """

    option_heads: bool
    target: Target
    nature: Nature = "nominal"
    model_input: bool = False
    privileged: bool = False
    defaults: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        require(self.target in TARGETS, "target", self.target, f"one of {list(TARGETS)}")
        require(self.nature in NATURES, "nature", self.nature, f"one of {list(NATURES)}")
        if self.privileged:
            require(self.model_input, "privileged", True, "given with model_input")
            require(self.nature != "per-step", "nature", self.nature, "fixed per episode")

    @property
    def randomised(self) -> bool:
        """Whether episodes act in models of the set other than the nominal."""
        return self.nature in ("uniform", "worst", "fixed")


# The episode-static adversary's defaults: evenly spaced sets, targets clipped to returns.
_WORST_DEFAULTS = (("uncertainty_kind", "even"), ("bounded_targets", True))

Q_ALGORITHMS: dict[str, QSwitches] = {
    "dqn": QSwitches(option_heads=False, target="nominal"),
    "odqn": QSwitches(option_heads=True, target="nominal"),
    "rodqn": QSwitches(option_heads=True, target="min"),
    "soft-robust": QSwitches(option_heads=True, target="mean"),
    "dr": QSwitches(option_heads=True, target="nominal", nature="uniform"),
    "dr-worst": QSwitches(
        option_heads=True, target="nominal", nature="worst", defaults=_WORST_DEFAULTS
    ),
    "oracle": QSwitches(option_heads=True, target="nominal", nature="fixed"),
    "rodqn-cvar": QSwitches(option_heads=True, target="cvar"),
    "rodqn-eps": QSwitches(option_heads=True, target="contamination"),
    "rodqn-double": QSwitches(option_heads=True, target="double"),
    "static-robust": QSwitches(option_heads=True, target="per-model", model_input=True),
    "odqn-adversary": QSwitches(option_heads=True, target="nominal", nature="per-step"),
    "static-robust-dr": QSwitches(
        option_heads=True, target="per-model", nature="uniform", model_input=True
    ),
    "static-robust-worst": QSwitches(
        option_heads=True,
        target="per-model",
        nature="worst",
        model_input=True,
        defaults=_WORST_DEFAULTS,
    ),
    # The universal reference: Q(s, a, omega) over the set, acting at the true omega and
    # bootstrapping its own transitions at it (DQN on the state and the model's omega).
    "universal": QSwitches(
        option_heads=True,
        target="nominal",
        nature="uniform",
        model_input=True,
        privileged=True,
    ),
}

# The values of the fields that default to the algorithm's, for algorithms that set none.
GENERAL_DEFAULTS = (("uncertainty_kind", "sampled"), ("bounded_targets", False))
