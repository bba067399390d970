"""Short fixed-seed runs of every ``--algo``: the numbers a refactor must not change.

``python tests/golden_runs.py [ALGO ...]`` records them in ``tests/data/golden_runs.json``,
one record per machine (:func:`machine`); ``test_golden_runs.py`` recomputes them and
compares bit for bit with the record of the machine it runs on.
"""

from __future__ import annotations

import functools
import json
import os
import sys

import jax
import numpy as np

# A few thousand steps each: enough to fill buffers, learn, and touch every code path.
DEEP = dict(max_steps=2_000, chunk_steps=1_000, learning_starts=500, buffer_size=1_000)
AC = dict(max_steps=1_024, chunk_steps=512, num_envs=4, num_steps=64, return_window=8)
RUNS: dict[str, dict] = {
    "dqn": DEEP,
    "odqn": DEEP,
    "rodqn": DEEP,
    "soft-robust": DEEP,
    "dr": DEEP,
    "rodqn-cvar": DEEP,
    "rodqn-eps": DEEP,
    "rodqn-double": DEEP,
    "static-robust": DEEP,
    "odqn-adversary": DEEP,
    "static-robust-dr": DEEP,
    "dr-worst": DEEP,
    "oracle": dict(DEEP, acting_model=2),
    "static-robust-worst": DEEP,
    # A box set: the robust min searched by projected gradient, the per-model target drawn.
    "rodqn-box": dict(
        DEEP,
        algo="rodqn",
        uncertainty=("CartPole:length=0.5~5,masspole=0.05~0.5",),
        max_steps=1_000,
        chunk_steps=500,
        learning_starts=500,
        box_steps=4,
    ),
    "static-robust-box": dict(DEEP, algo="static-robust", uncertainty=("Acrobot:link_mass_1=1~5",)),
    "misspecified": dict(max_steps=2_000, chunk_steps=1_000),
    "asap": dict(max_steps=2_000, chunk_steps=1_000),
    "robust-asap": dict(max_steps=2_000, chunk_steps=1_000),
    "ropi": dict(num_envs=4, rollout_steps=50, max_steps=800, chunk_steps=400),
    "ppo": AC,
    "ppo-dr": AC,
    "ppo-dr-worst": AC,
    "epopt": AC,
    "deep-ropi": AC,
    "deep-ropi-cvar": AC,
    "deep-ropi-eps": AC,
    "ppo-dr-box": dict(
        AC, algo="ppo-dr-worst", uncertainty=("CartPole:length=0.5~5,masspole=0.05~0.5",)
    ),
}
AUDIT = "audit"  # not an algorithm: :func:`audit_fingerprint`
# The runs the default suite checks, one per code path: the robust min, the worst nature
# with bounded targets (and the audit of its run), the per-step adversary, the model input
# and per-model target over a box, the linear robust critic and ROPI, the actor-critic's
# worst nature over a box and its robust critic. ``ROBUST_OPTIONS_GOLDEN=all`` checks all.
DEFAULT = ("rodqn", "dr-worst", "odqn-adversary", "static-robust-box", "robust-asap", "ropi")
DEFAULT += ("ppo-dr-box", "deep-ropi", AUDIT)
PATH = os.path.join(os.path.dirname(__file__), "data", "golden_runs.json")
MACHINE_KEY = "_machine"


def machine() -> dict[str, str]:
    """What decides the bits of a run besides the code: the CPU and jax.

    XLA compiles for the host CPU (its instruction set and its model's tuning), so another
    CPU (or jaxlib) may sum in another order: two CPUs with the same vector units and the
    same model name gave ROPI's gradient norms 1e-7 apart, hence ``cpu_id`` (vendor,
    family, model, stepping).
    """
    info: dict[str, str] = {}
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            for line in f:
                name, _, value = line.partition(":")
                info.setdefault(name.strip(), value.strip())
    wanted = ("avx", "avx2", "avx512f", "fma", "sse4_2", "neon", "asimd")
    flags = " ".join(x for x in wanted if x in info.get("flags", "").split())
    cpu_id = " ".join(info.get(k, "?") for k in ("vendor_id", "cpu family", "model", "stepping"))
    return {"jax": jax.__version__, "jaxlib": jax.lib.__version__, "cpu_flags": flags,
            "cpu_model": info.get("model name", ""), "cpu_id": cpu_id}  # fmt: skip


def load_records() -> list[dict]:
    """Every machine's record: its :data:`MACHINE_KEY` and, per algo, its fingerprint."""
    if not os.path.exists(PATH):
        return []
    with open(PATH) as f:
        return json.load(f)["records"]


def records_like(records: list[dict], here: dict[str, str]) -> list[dict]:
    """The records made on machines like ``here``: every field a record's key names is
    here's (a record made before a field was added to :func:`machine` lacks that field)."""
    return [r for r in records if all(here.get(k) == v for k, v in r[MACHINE_KEY].items())]


def leaf_sum(x: jax.Array) -> float:
    """The sum of one state leaf in float64 (raw key data for typed keys)."""
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return np.asarray(x, np.float64).sum()


@functools.cache  # the audit audits dr-worst's run: one training per process
def trained(name: str) -> tuple:
    """``(algorithm, final state of 2 seeds, every chunk's metrics)`` of golden run ``name``."""
    from robust_options import algorithms

    settings = dict(RUNS[name])
    algorithm = algorithms.make_train(settings.pop("algo", name), settings)
    keys = jax.random.split(jax.random.key(0), 2)
    state = jax.jit(jax.vmap(algorithm.start))(keys)
    run_chunk = jax.jit(jax.vmap(algorithm.run_chunk))
    out: dict[str, list] = {}
    for _ in range(algorithm.num_chunks):
        state, metrics = run_chunk(state)
        for name, value in sorted(metrics.items()):
            out.setdefault(name, []).append(np.asarray(value, np.float64).tolist())
    return algorithm, state, out


def fingerprint(name: str) -> dict[str, list]:
    """Every chunk's metrics and the sum of every final state leaf, for 2 seeds; for
    :data:`AUDIT`, the audit's every number."""
    if name == AUDIT:
        return audit_fingerprint()
    _, state, metrics = trained(name)
    out = dict(metrics)
    # Sorted, so that renaming or regrouping the state's fields keeps the fingerprint.
    out["state_leaf_sums"] = sorted(float(leaf_sum(x)) for x in jax.tree.leaves(state))
    return out


def audit_fingerprint() -> dict[str, list]:
    """A small audit (search, halved stages, race, fresh episodes) of dr-worst's golden run
    over a 2-D CartPole box: every model and return it reports."""
    from robust_options import audit
    from robust_options.envs import boxes as model_boxes

    algorithm, state, _ = trained("dr-worst")
    box = model_boxes.box(
        algorithm.sets["CartPole"].nominal, length=(0.5, 5.0), force_mag=(5.0, 15.0)
    )
    result = audit.audit_run(
        algorithm, state, "CartPole", box, budget=24, search_episodes=4, fresh_episodes=8,
        shortlist=3, validation_episodes=8, finalists=2, final_episodes=8,
        tie_mass=audit.TIE_MASS, lanes=16, devices=1,
    )  # fmt: skip
    numbers = ("search_return", "validation_return", "fresh_return", "fresh_ci", "evaluations",
               "grid_search_return", "grid_fresh_return", "grid_fresh_ci")  # fmt: skip
    as_list = lambda x: np.asarray(x, np.float64).tolist()
    out = {n: [as_list(getattr(s, n)) for s in result.seeds] for n in numbers}
    out["worst"] = [[s.worst[f] for f in box.fields] for s in result.seeds]
    out["grid_worst"] = [[s.grid_worst[f] for f in box.fields] for s in result.seeds]
    out["progress"] = [np.asarray(s.progress, np.float64).tolist() for s in result.seeds]
    out["stages"] = [[c.whole, c.models] for c in result.stages.values()]
    return out


def main() -> None:
    algos = sys.argv[1:] or [*RUNS, AUDIT]
    unknown = sorted(set(algos) - set(RUNS) - {AUDIT})
    if unknown:
        raise SystemExit(f"no golden run for {unknown}; known: {sorted(RUNS)}")
    here, records = machine(), load_records()
    old = next((r for r in records if r[MACHINE_KEY] == here), None)
    if sys.argv[1:] and old is None:
        raise SystemExit(f"{PATH} holds no record of this machine ({here}); record all algos")
    record = dict(old or {}) if sys.argv[1:] else {}  # some algos re-recorded: keep the rest
    record.update({algo: fingerprint(algo) for algo in algos})
    record[MACHINE_KEY] = here
    records = [r for r in records if r is not old] + [record]
    os.makedirs(os.path.dirname(PATH), exist_ok=True)
    with open(PATH, "w") as f:
        json.dump({"records": records}, f, indent=1)
    print(f"wrote {PATH} ({len(records)} machines): {', '.join(algos)} on {here}")


if __name__ == "__main__":
    main()
