"""Scoring models: every seed's returns in its own models, and a stage's mean returns.

:func:`returns_fn` steps a saved policy's episodes in batches of models, on the same
episode keys for every model (common random numbers: two candidates differ only by their
params, so a stage compares models, not episode noise). :func:`stage_scorer` turns those
returns into each model's mean over one stage's episodes.

Every model is scored on every episode of its stage. ``tie_mass=`` halves where returns
vary instead: a model is scored on the first half of the stage's episodes, and on the rest
only where those returns are nearly all one value above the task's floor (:func:`tied`),
where a policy's rare failures decide the mean and half the episodes may hold none of
them. It is faster where returns vary, but on flat stretches of a 1-D range it picks a
model a little better than a dense grid's worst more often (BENCHMARKS.md, "Audit").

An audit by regret scores each episode as the agent seed's return minus a
:class:`Reference` run's mean return over its seeds in the same model and episode
(:func:`regret_scores`, :func:`reference_returns_fn`): minimised, as returns are, those
scores give the model of the largest regret, with every stage and key of the audit kept.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import envs
from robust_options.algorithm import Algorithm
from robust_options.envs.boxes import Box
from robust_options.evaluate import evaluate_episodes, replicated

# Episodes stepped side by side per seed (evaluate_grid's work queue): a finished lane
# starts the next episode, so a rare long episode (Acrobot's) does not hold a whole batch.
# The best count is the hardware's: ``audit_run(..., lanes=)``. The lanes are split over
# the devices (``devices=``; :func:`default_devices`).
LANES = 256
# A stage of more episodes than ``lanes`` runs as a queue about this many episodes deep
# (:func:`queue_width`): each lane's last episode, which the others wait for, is then a
# small share of its work. A deeper queue steps fewer lanes for more steps; this depth was
# tuned on a CPU (BENCHMARKS.md, "Audit").
QUEUE_DEPTH = 32
# Halving where returns vary (``audit_run(..., tie_mass=TIE_MASS)``, :func:`stage_scorer`):
# a model is scored on the first half of a stage's episodes, and on all of them where this
# share of that half's returns is one value above the task's floor. Near the return cap a
# policy that rarely fails scores the cap on most models of half a stage, and the search
# would rank ties.
TIE_MASS = 0.9

Returns = Callable[[Any, jax.Array, jax.Array], jax.Array]
Scorer = Callable[[str, np.ndarray, jax.Array, int], tuple[np.ndarray, np.ndarray]]


class StageCount(NamedTuple):
    """What one stage of an audit scored, summed over seeds."""

    models: int  # models scored
    whole: int  # of them, those scored on every episode of the stage (tied ones)
    episodes: int  # episodes run


def check_tie_mass(tie_mass: float | None) -> None:
    """``tie_mass`` is a share of a stage's episodes, in ``(0, 1]``, or ``None``."""
    if tie_mass is not None and (isinstance(tie_mass, bool) or not 0 < tie_mass <= 1):
        raise ValueError(f"tie_mass must be in (0, 1] or None, got {tie_mass!r}")


def default_devices(lanes: int | None) -> int:
    """Every device jax has (on a CPU, :func:`~robust_options.devices.request_cpu_devices`
    makes one per core), but no more than ``lanes``."""
    return min(jax.device_count(), lanes or jax.device_count())


def queue_width(episodes: int, lanes: int | None) -> int | None:
    """The lanes a stage of ``episodes`` episodes per seed steps side by side: all of
    them (a vmapped loop) where they fit in ``lanes``; else a queue of ``lanes``, narrowed
    to a power of two near ``episodes / QUEUE_DEPTH``. The same episodes either way: a
    queue's width changes which lane runs an episode, not its steps."""
    if lanes is None or episodes <= lanes:
        return lanes
    return min(lanes, 1 << max(0, (episodes // QUEUE_DEPTH).bit_length() - 1))


def _seed_returns(
    algorithm: Algorithm, task: str, box: Box, lanes: int | None, devices: int
) -> Callable[[Any, jax.Array, jax.Array], jax.Array]:
    """``f(seed_state, values, episode_keys) -> returns``: one seed's ``(models, episodes)``
    returns in the ``(models, d)`` models of ``values`` (:func:`returns_fn`'s, unjitted)."""
    index = algorithm.tasks.index(task)
    env = envs.make(task)

    def one_seed(seed_state: Any, values: jax.Array, episode_keys: jax.Array) -> jax.Array:
        policy = algorithm.policy(seed_state, index)
        params = box.params_at(values)
        width = queue_width(values.shape[0] * episode_keys.shape[0], lanes)
        returns, _ = evaluate_episodes(
            env, policy, params, episode_keys, lanes=width, devices=devices
        )
        return returns

    return one_seed


def _jitted(f: Returns, devices: int) -> Returns:
    """``f`` jitted, its arguments put on every one of ``devices`` devices first."""
    f = jax.jit(f)
    if devices == 1:
        return f
    sharding = replicated(devices)
    return lambda state, values, keys: f(*jax.device_put((state, values, keys), sharding))


def returns_fn(
    algorithm: Algorithm,
    task: str,
    box: Box,
    lanes: int | None = LANES,
    devices: int = 1,
) -> Returns:
    """``f(state, values, episode_keys) -> returns``: every seed's returns in its own models.

    ``state`` holds every seed (leading axis), ``values`` is ``(seeds, models, d)`` in
    the box's fields and units, ``episode_keys`` is ``(episodes,)``, one key per episode,
    the same for every seed and model (common random numbers); the returns are
    ``(seeds, models, episodes)``. One jitted ``vmap`` over seeds of
    :func:`~robust_options.evaluate.evaluate_episodes`, ``lanes`` episodes per seed
    stepped side by side at most (``None``: all of them; :func:`queue_width`), split over
    ``devices`` devices.
    """
    one_seed = _seed_returns(algorithm, task, box, lanes, devices)
    return _jitted(jax.vmap(one_seed, in_axes=(0, 0, None)), devices)


def reference_returns_fn(
    algorithm: Algorithm,
    task: str,
    box: Box,
    lanes: int | None = LANES,
    devices: int = 1,
) -> Returns:
    """``f(reference_state, values, episode_keys) -> returns``: a reference run's mean
    return over its seeds in every agent seed's models, episode by episode.

    ``reference_state`` holds the reference's seeds (its own leading axis, of any length),
    ``values`` and ``episode_keys`` are :func:`returns_fn`'s (the agent's seeds' models),
    and the returns are ``(seeds, models, episodes)``, as the agent's: every reference seed
    runs every agent seed's models on the same episodes, laid out as the agent's, and
    ``[s, m, e]`` is their mean at ``values[s, m]`` in episode ``e``. A policy told the
    model (:class:`~robust_options.evaluate.Privileged`) is handed each model's params.
    """
    one_seed = _seed_returns(algorithm, task, box, lanes, devices)
    every = jax.vmap(jax.vmap(one_seed, in_axes=(None, 0, None)), in_axes=(0, None, None))
    return _jitted(lambda state, values, keys: every(state, values, keys).mean(axis=0), devices)


class Reference(NamedTuple):
    """A run an audit measures each seed's regret against: restored (``algorithm``, ``state``
    of every seed) and, as reported, its directory ``run`` and algorithm ``algo``."""

    algorithm: Algorithm
    state: Any
    run: str
    algo: str


def regret_scores(agent: Returns, reference: Returns, reference_state: Any) -> Returns:
    """``f(state, values, episode_keys)``: :func:`returns_fn`'s ``agent`` returns minus
    :func:`reference_returns_fn`'s ``reference`` ones (on ``reference_state``), per seed,
    model and episode. Their mean over a stage's episodes is minus the seed's regret
    there (the reference's mean return minus the seed's), so the audit's minimisation,
    run on these scores, searches for the largest regret."""

    def scores(state: Any, values: jax.Array, episode_keys: jax.Array) -> np.ndarray:
        mine = np.asarray(agent(state, values, episode_keys))
        return mine - np.asarray(reference(reference_state, values, episode_keys))

    return scores


def return_floor(task: str, box: Box) -> float:
    """The lowest return an episode of the box can have (a box varies real fields, not
    the episode cap): Acrobot's -500 at its nominal cap, CartPole's 0."""
    return envs.TASKS[task].return_range(int(box.nominal.max_steps_in_episode))[0]


def tied(returns: np.ndarray, floor: float, mass: float) -> np.ndarray:
    """``(...,)`` booleans for ``(..., episodes)`` returns: at least ``mass`` of a model's
    returns share one value, and that value is above ``floor``. Such a model's mean is
    decided by its rare other episodes (a near-perfect policy's failures), which half of
    a stage's episodes may not hold; a mode at the floor cannot be undercut by them."""
    flat = returns.reshape(-1, returns.shape[-1])
    out = np.empty(len(flat), bool)
    for i, row in enumerate(flat):
        values, counts = np.unique(row, return_counts=True)
        out[i] = counts.max() >= mass * len(row) and values[counts.argmax()] > floor
    return out.reshape(returns.shape[:-1])


def _padded_indices(chosen: np.ndarray) -> np.ndarray:
    """``(seeds, k)`` indices of each seed's ``True`` models (``chosen`` is ``(seeds, m)``),
    repeated to fill ``k``: the most any seed has, rounded up to a power of two (at most
    ``m``), so that a stage compiles for a few shapes only."""
    most = int(chosen.sum(axis=1).max())
    k = min(1 << (most - 1).bit_length(), chosen.shape[1])
    return np.stack(
        [np.resize(np.flatnonzero(row), k) if row.any() else np.zeros(k, int) for row in chosen]
    )


def stage_scorer(
    returns: Returns,
    state: Any,
    floor: float,
    tie_mass: float | None,
    counts: dict[str, StageCount],
) -> Scorer:
    """``score(stage, values, key, episodes) -> (means, episodes each)``, both
    ``(seeds, models)``: each model's mean return on the stage's episodes
    (``jax.random.split(key, episodes)``), each stage's work added to ``counts[stage]``.

    With ``tie_mass`` (halving where returns vary), a model is scored on the stream's
    first half, and on the rest too where those returns are :func:`tied` (at least
    ``tie_mass`` of them at one value above ``floor``); ``None`` scores every model on
    every episode. A near-perfect policy's models then get every episode, where one rare
    failure moves a mean, and others half of them, where the mean's noise is that of
    returns that vary anyway."""

    def score(
        stage: str, values: np.ndarray, key: jax.Array, episodes: int
    ) -> tuple[np.ndarray, np.ndarray]:
        keys = jax.random.split(key, episodes)
        half = episodes if tie_mass is None else (episodes + 1) // 2
        first = np.asarray(returns(state, jnp.asarray(values), keys[:half]))
        means, scored = first.mean(axis=2), np.full(first.shape[:2], half)
        whole = tied(first, floor, tie_mass) if half < episodes else np.zeros(means.shape, bool)
        if whole.any():
            idx = _padded_indices(whole)
            extended = jnp.asarray(np.take_along_axis(values, idx[..., None], 1))
            rest = np.asarray(returns(state, extended, keys[half:]))
            for s, row in enumerate(whole):
                models = np.flatnonzero(row)
                both = np.concatenate([first[s, models], rest[s, : len(models)]], axis=1)
                means[s, models], scored[s, models] = both.mean(axis=1), episodes
        before = counts.get(stage, StageCount(0, 0, 0))
        counts[stage] = StageCount(
            before.models + means.size,
            before.whole + int(whole.sum()),
            before.episodes + int(scored.sum()),
        )
        return means, scored

    return score
