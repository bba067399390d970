"""Short fixed-seed runs of every ``--algo``: the numbers a refactor must not change.

``python tests/golden_runs.py [ALGO ...]`` records them in ``tests/data/golden_runs.json``,
one record per machine (:func:`machine`); ``test_golden_runs.py`` recomputes them and
compares bit for bit with the record of the machine it runs on.
"""

from __future__ import annotations

import json
import os
import sys

import jax
import numpy as np

# A few thousand steps each: enough to fill buffers, learn, and touch every code path.
DEEP = dict(max_steps=2_000, chunk_steps=1_000, learning_starts=500, buffer_size=1_000)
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
    "misspecified": dict(chunk_steps=1_000, num_chunks=2),
    "asap": dict(chunk_steps=1_000, num_chunks=2),
    "robust-asap": dict(chunk_steps=1_000, num_chunks=2),
    "ropi": dict(num_envs=4, rollout_steps=50, chunk_iterations=2, num_chunks=2),
}
# The agents of main before the deep/ move: the suite replays these; the later ones are
# recorded too (``python tests/golden_runs.py``) and tested by their own brute-force tests.
ORIGINAL = (
    "dqn",
    "odqn",
    "rodqn",
    "soft-robust",
    "dr",
    "misspecified",
    "asap",
    "robust-asap",
    "ropi",
)
PATH = os.path.join(os.path.dirname(__file__), "data", "golden_runs.json")
MACHINE_KEY = "_machine"


def machine() -> dict[str, str]:
    """What decides the bits of a run besides the code: the CPU and jax.

    XLA compiles for the host CPU (its instruction set and its model's tuning), so another
    CPU (or jaxlib) may sum in another order: two CPUs with the same vector units gave
    ROPI's gradient norms 1e-7 apart. A record is compared bit for bit only where all of
    these match.
    """
    flags = model = ""
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            lines = f.readlines()
        line = next((x for x in lines if x.startswith("flags")), "")
        wanted = ("avx", "avx2", "avx512f", "fma", "sse4_2", "neon", "asimd")
        flags = " ".join(x for x in wanted if x in line.split())
        model = next((x.split(":", 1)[1].strip() for x in lines if x.startswith("model name")), "")
    return {"jax": jax.__version__, "jaxlib": jax.lib.__version__, "cpu_flags": flags,
            "cpu_model": model}  # fmt: skip


def load_records() -> list[dict]:
    """Every machine's record: its :data:`MACHINE_KEY` and, per algo, its fingerprint."""
    if not os.path.exists(PATH):
        return []
    with open(PATH) as f:
        return json.load(f)["records"]


def record_of(records: list[dict], here: dict[str, str]) -> dict | None:
    """The record made on a machine like ``here``, if any."""
    return next((r for r in records if r[MACHINE_KEY] == here), None)


def leaf_sum(x: jax.Array) -> float:
    """The sum of one state leaf in float64 (raw key data for typed keys)."""
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return np.asarray(x, np.float64).sum()


def fingerprint(algo: str) -> dict[str, list]:
    """Every chunk's metrics and the sum of every final state leaf, for 2 seeds."""
    from robust_options import algorithms

    built = algorithms.build(algo, dict(RUNS[algo]))
    trainer = built.trainer
    keys = jax.random.split(jax.random.key(0), 2)
    state = jax.jit(jax.vmap(trainer.init))(keys)
    run_chunk = jax.jit(jax.vmap(trainer.run_chunk))
    out: dict[str, list] = {}
    for _ in range(trainer.num_chunks):
        state, metrics = run_chunk(state)
        for name, value in sorted(metrics.items()):
            out.setdefault(name, []).append(np.asarray(value, np.float64).tolist())
    # Sorted, so that renaming or regrouping the state's fields keeps the fingerprint.
    out["state_leaf_sums"] = sorted(float(leaf_sum(x)) for x in jax.tree.leaves(state))
    return out


def main() -> None:
    algos = sys.argv[1:] or list(RUNS)
    unknown = sorted(set(algos) - set(RUNS))
    if unknown:
        raise SystemExit(f"no golden run for {unknown}; known: {sorted(RUNS)}")
    here, records = machine(), load_records()
    record = record_of(records, here)
    if sys.argv[1:] and record is None:
        raise SystemExit(f"{PATH} holds no record of this machine ({here}); record all algos")
    record = dict(record or {}) if sys.argv[1:] else {}  # some algos re-recorded: keep the rest
    record.update({algo: fingerprint(algo) for algo in algos})
    record[MACHINE_KEY] = here
    records = [r for r in records if r[MACHINE_KEY] != here] + [record]
    os.makedirs(os.path.dirname(PATH), exist_ok=True)
    with open(PATH, "w") as f:
        json.dump({"records": records}, f, indent=1)
    print(f"wrote {PATH} ({len(records)} machines): {', '.join(algos)} on {here}")


if __name__ == "__main__":
    main()
