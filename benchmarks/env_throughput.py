"""Environment throughput: steps/s of random-action rollouts, ours next to the references.

Every JAX environment (ours and gymnax's) runs through one harness, :func:`make_rollout`:
``jit`` of a ``lax.scan`` over steps of a ``vmap`` over environments, with auto-reset,
random actions drawn each step with ``jax.random.randint`` and one step key per
environment from ``jax.random.split``. The params are an argument of the jitted function
(never a closed-over constant that XLA could fold), shared by all environments or one
model per environment (the per-env rows: a grid of pole lengths / link-1 masses, the
shape of a robust backup or a domain-randomised batch), or, as most users of gymnax write
it, closed over (the ``closed`` rows: constants XLA may fold; for Acrobot also with the
paper's two torques, ``closed-2a``). The rollout accumulates the
rewards and the first observation component and returns the final state, so XLA cannot
eliminate any of the work. gymnasium's numpy ``CartPoleVectorEnv`` runs the same
rollout as a Python loop with actions from numpy.

Compilation is timed separately (``lower`` + ``compile``) and excluded from the
throughput; each measurement is repeated and the median is reported. Like is compared
with like: CartPole with gymnasium's 500-step episodes and Acrobot with its three
torques (``envs.*.GYMNASIUM_V1``).

    python benchmarks/env_throughput.py                 # the table in BENCHMARKS.md
    python benchmarks/env_throughput.py --quick         # small defaults, about a minute
    python benchmarks/env_throughput.py --smoke         # tiny defaults: check that it runs
    python benchmarks/env_throughput.py --out results/throughput.json
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import importlib.metadata
import io
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import envs

ENV_NAMES = ("CartPole", "Acrobot")
GYMNAX_IDS = {"CartPole": "CartPole-v1", "Acrobot": "Acrobot-v1"}
CLOSED_LABELS = {"CartPole": ("closed",), "Acrobot": ("closed", "closed-2a")}
GYMNASIUM_PARAMS = {"CartPole": envs.cartpole.GYMNASIUM_V1, "Acrobot": envs.acrobot.GYMNASIUM_V1}
MIN_SCAN_STEPS = 16  # scan length bounds, whatever the batch: long enough to time,
MAX_SCAN_STEPS = 2**16  # short enough that batch 1 takes a fraction of a second
MAX_PYTHON_STEPS = 2_000  # gymnasium's Python loop: enough calls to time, not minutes

# step(key, state, action, params) -> (obs, state, reward, done), one environment.
StepFn = Callable[[jax.Array, Any, jax.Array, Any], tuple[jax.Array, Any, jax.Array, jax.Array]]
ResetFn = Callable[[jax.Array, Any], tuple[jax.Array, Any]]


@dataclasses.dataclass(frozen=True)
class JaxSubject:
    """One JAX environment implementation, adapted to the harness's signature."""

    env: str
    impl: str
    reset: ResetFn
    step: StepFn
    num_actions: int
    params: Any  # one model (shared) or a batch with a leading environment axis (per-env)
    per_env: bool
    label: str = "shared"  # the params column: shared, per-env, closed or closed-2a


@dataclasses.dataclass(frozen=True)
class Prepared:
    """One row, ready to time: ``run()`` does one rollout of ``batch * steps`` env steps."""

    env: str
    impl: str
    params: str  # "shared" or "per-env"
    batch: int
    steps: int  # scan length (JAX) or loop length (numpy)
    compile_s: float | None  # None where nothing is compiled (numpy)
    run: Callable[[], None]


@dataclasses.dataclass(frozen=True)
class Result:
    """One measured row of the table."""

    env: str
    impl: str
    params: str
    batch: int
    steps: int
    compile_s: float | None
    steps_per_s: float  # median over the repeats
    steps_per_s_all: tuple[float, ...]


# ---- subjects ---------------------------------------------------------------------------
def ours(env_name: str, batch: int, per_env: bool, label: str = "") -> JaxSubject:
    """Our environment at gymnasium's settings; per-env: one model per environment;
    ``closed-2a``: Acrobot with the paper's two torques."""
    env = envs.make(env_name)
    params = GYMNASIUM_PARAMS[env_name]
    if label == "closed-2a":
        params = params.replace(torques=jnp.array([-1.0, 1.0]))
    if per_env:
        task = envs.TASKS[env_name]  # the paper's uncertain field, over its range
        values = np.linspace(*task.range, batch)
        params = envs.sets.from_values(params, **{task.field: values}).params

    def step(key: jax.Array, state: Any, action: jax.Array, params: Any) -> tuple:
        obs, state, reward, done, _ = env.step(key, state, action, params)
        return obs, state, reward, done

    label = label or ("per-env" if per_env else "shared")
    num_actions = env.num_actions(params)
    return JaxSubject(env_name, "ours", env.reset, step, num_actions, params, per_env, label)


def gymnax_subject(env_name: str, label: str = "shared") -> JaxSubject:
    """gymnax's environment with its default (gymnasium v1) params, shared or closed
    over; ``closed-2a``: Acrobot with two torques."""
    import gymnax

    env, params = gymnax.make(GYMNAX_IDS[env_name])
    num_actions = env.num_actions
    if label == "closed-2a":
        params, num_actions = params.replace(available_torque=jnp.array([-1.0, 1.0])), 2

    def step(key: jax.Array, state: Any, action: jax.Array, params: Any) -> tuple:
        out = env.step(key, state, action, params)
        # gymnax >= 1.0 returns (obs, state, reward, terminated, truncated, info);
        # earlier releases (obs, state, reward, done, info).
        done = out[3] | out[4] if len(out) == 6 else out[3]
        return out[0], out[1], out[2], done

    return JaxSubject(env_name, "gymnax", env.reset, step, num_actions, params, False, label)


def gymnax_missing() -> str | None:
    """``None`` if gymnax imports, else why not."""
    try:
        import gymnax  # noqa: F401
    except Exception as err:  # any import-time failure means: skip its rows
        return f"{type(err).__name__}: {err}"
    return None


# ---- the JAX harness ----------------------------------------------------------------------
def make_rollout(
    subject: JaxSubject, batch: int, scan_steps: int, unroll: int
) -> Callable[[jax.Array, Any], tuple[Any, jax.Array, jax.Array]]:
    """``rollout(key, params) -> (final_state, reward_sum, obs0_sum)`` of random actions.

    The same function for every JAX environment: only ``subject`` differs. A ``closed``
    subject ignores the ``params`` argument and closes over its own.
    """
    params_axis = 0 if subject.per_env else None
    reset = jax.vmap(subject.reset, in_axes=(0, params_axis))
    step = jax.vmap(subject.step, in_axes=(0, 0, 0, params_axis))
    closed = subject.label.startswith("closed")

    def rollout(key: jax.Array, params: Any) -> tuple[Any, jax.Array, jax.Array]:
        params = subject.params if closed else params
        key, reset_key = jax.random.split(key)
        obs, state = reset(jax.random.split(reset_key, batch), params)

        def body(carry, _):
            key, state, reward_sum, obs0_sum = carry
            key, action_key, step_key = jax.random.split(key, 3)
            action = jax.random.randint(action_key, (batch,), 0, subject.num_actions)
            obs, state, reward, _ = step(jax.random.split(step_key, batch), state, action, params)
            return (key, state, reward_sum + reward, obs0_sum + obs[:, 0]), None

        zeros = jnp.zeros(batch, jnp.float32)
        carry = (key, state, zeros, obs[:, 0])
        (_, state, reward_sum, obs0_sum), _ = jax.lax.scan(
            body, carry, None, length=scan_steps, unroll=unroll
        )
        return state, reward_sum, obs0_sum

    return rollout


def prepare_jax(subject: JaxSubject, batch: int, scan_steps: int, unroll: int) -> Prepared:
    """Compiles the rollout (timed: ``lower`` + ``compile``) and runs it once to warm up."""
    rollout = jax.jit(make_rollout(subject, batch, scan_steps, unroll))
    key = jax.random.key(0)
    start = time.perf_counter()
    compiled = rollout.lower(key, subject.params).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(key, subject.params))

    def run() -> None:
        jax.block_until_ready(compiled(key, subject.params))

    return Prepared(subject.env, subject.impl, subject.label, batch, scan_steps, compile_s, run)


# ---- gymnasium's numpy vector env ---------------------------------------------------------
def prepare_gymnasium_vector(batch: int, num_steps: int) -> Prepared:
    """gymnasium's ``CartPoleVectorEnv`` (500-step episodes), random actions from numpy.

    The loop does what the JAX rollout does: draw actions, step (auto-reset inside),
    accumulate the rewards and the first observation component. Warmed up once.
    """
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

    env = CartPoleVectorEnv(num_envs=batch, max_episode_steps=500)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)

    def run() -> None:
        reward_sum, obs0_sum = np.zeros(batch, np.float32), obs[:, 0].copy()
        for _ in range(num_steps):
            step_obs, reward, *_ = env.step(rng.integers(0, 2, size=batch))
            reward_sum += reward
            obs0_sum += step_obs[:, 0]

    run()
    return Prepared("CartPole", "gymnasium-vector", "shared", batch, num_steps, None, run)


def measure(group: Sequence[Prepared], repeats: int) -> list[Result]:
    """Times every row of ``group`` ``repeats`` times, interleaved, and keeps the medians.

    Interleaving (row 1, row 2, ..., row 1, row 2, ...) exposes the rows compared in a
    ratio to the same drift in machine load.
    """
    rates: list[list[float]] = [[] for _ in group]
    for _ in range(repeats):
        for row, row_rates in zip(group, rates, strict=True):
            start = time.perf_counter()
            row.run()
            row_rates.append(row.batch * row.steps / (time.perf_counter() - start))
    return [
        Result(
            row.env,
            row.impl,
            row.params,
            row.batch,
            row.steps,
            row.compile_s,
            statistics.median(row_rates),
            tuple(row_rates),
        )
        for row, row_rates in zip(group, rates, strict=True)
    ]


# ---- the run ------------------------------------------------------------------------------
def scan_steps_for(batch: int, total_steps: int) -> int:
    """Scan length so that one run takes about ``total_steps`` environment steps."""
    return min(MAX_SCAN_STEPS, max(MIN_SCAN_STEPS, total_steps // batch))


def prepare_group(
    env_name: str, batch: int, args: argparse.Namespace, with_gymnax: bool
) -> list[Prepared]:
    """Every row of one (env, batch) cell: ours shared, per-env and closed, gymnax shared
    and closed, gymnasium; Acrobot also closed over with two torques."""
    n = scan_steps_for(batch, args.steps)
    closed = CLOSED_LABELS[env_name]
    subjects = [ours(env_name, batch, False), ours(env_name, batch, True)]
    subjects += [ours(env_name, batch, False, label) for label in closed]
    if with_gymnax:
        subjects += [gymnax_subject(env_name, label) for label in ("shared", *closed)]
    group = [prepare_jax(s, batch, n, args.unroll) for s in subjects]
    if env_name == "CartPole" and not args.no_gymnasium:
        group.append(prepare_gymnasium_vector(batch, min(n, MAX_PYTHON_STEPS)))
    return group


def run(args: argparse.Namespace, with_gymnax: bool) -> list[Result]:
    """Every row of the table, printing each (env, batch) cell as it is measured."""
    results = []
    for env_name in args.envs:
        for batch in args.batches:
            group = prepare_group(env_name, batch, args, with_gymnax)
            cell = measure(group, args.repeats)
            print("\n".join(format_row(r) for r in cell), flush=True)
            results.extend(cell)
    return results


# ---- reporting ----------------------------------------------------------------------------
HEADER = (
    f"{'env':<9} {'impl':<17} {'params':<9} {'batch':>6} {'steps':>7} "
    f"{'compile s':>9} {'M steps/s':>10}  (min-max)"
)


def format_row(r: Result) -> str:
    """One table row: median and spread in millions of steps/s."""
    compile_s = "-" if r.compile_s is None else f"{r.compile_s:.2f}"
    spread = f"({min(r.steps_per_s_all) / 1e6:.3g}-{max(r.steps_per_s_all) / 1e6:.3g})"
    return (
        f"{r.env:<9} {r.impl:<17} {r.params:<9} {r.batch:>6} {r.steps:>7} "
        f"{compile_s:>9} {r.steps_per_s / 1e6:>10.3f}  {spread}"
    )


def ratios(results: Sequence[Result]) -> list[dict[str, Any]]:
    """Per (env, batch): ours/gymnax, ours/gymnasium-vector, per-env cost over shared."""
    rate = {(r.env, r.impl, r.params, r.batch): r.steps_per_s for r in results}
    rows = []
    for env, batch in dict.fromkeys((r.env, r.batch) for r in results):
        mine = rate.get((env, "ours", "shared", batch))
        if mine is None:
            continue
        per_env = rate.get((env, "ours", "per-env", batch))
        gymnax = rate.get((env, "gymnax", "shared", batch))
        vector = rate.get((env, "gymnasium-vector", "shared", batch))
        closed = {
            label: quotient(rate, (env, "ours", label, batch), (env, "gymnax", label, batch))
            for label in ("closed", "closed-2a")
        }
        rows.append(
            {
                "env": env,
                "batch": batch,
                "ours/gymnax": mine / gymnax if gymnax else None,
                "closed ours/gymnax": closed["closed"],
                "closed-2a ours/gymnax": closed["closed-2a"],
                "ours/gymnasium-vector": mine / vector if vector else None,
                "per-env cost": mine / per_env if per_env else None,
            }
        )
    return rows


def quotient(rate: dict, mine: tuple, theirs: tuple) -> float | None:
    """``rate[mine] / rate[theirs]``, or None where either row was not run."""
    a, b = rate.get(mine), rate.get(theirs)
    return a / b if a and b else None


def format_ratios(rows: Sequence[dict[str, Any]]) -> str:
    """The ratios table (``-`` where a reference was not run)."""
    names = ("ours/gymnax", "closed ours/gymnax", "closed-2a ours/gymnax",
             "ours/gymnasium-vector", "per-env cost")  # fmt: skip
    lines = [f"{'env':<9} {'batch':>6} " + " ".join(f"{n:>21}" for n in names)]
    for row in rows:
        cells = ("-" if row[n] is None else f"{row[n]:.2f}x" for n in names)
        lines.append(f"{row['env']:<9} {row['batch']:>6} " + " ".join(f"{c:>21}" for c in cells))
    return "\n".join(lines)


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    cpu = "unknown"
    if Path("/proc/cpuinfo").exists():
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    versions = {}
    for package in ("jax", "jaxlib", "gymnax", "gymnasium", "numpy"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "cpu": cpu,
        "nproc": os.cpu_count(),
        "python": platform.python_version(),
        "jax_backend": jax.default_backend(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "prng_impl": jax.config.jax_default_prng_impl,
        "load_average": os.getloadavg(),
        **versions,
    }


def write_out(path: Path, args: argparse.Namespace, results: Sequence[Result]) -> None:
    """Writes ``.json`` (everything) or ``.csv`` (the rows); never overwrites a file."""
    rows = [dataclasses.asdict(r) for r in results]
    if path.suffix == ".csv":
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
        content = text.getvalue()
    else:
        report = {
            "command": sys.argv,
            "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
            "machine": machine(),
            "results": rows,
            "ratios": ratios(results),
        }
        content = json.dumps(report, indent=2)
    with path.open("x", newline="") as f:  # "x": fails if the file exists
        f.write(content)
    print(f"wrote {path}")


# ---- CLI ----------------------------------------------------------------------------------
FULL = {"batches": [1, 256, 4096, 65536], "steps": 2**21, "repeats": 5}
QUICK = {"batches": [1, 256, 4096], "steps": 2**16, "repeats": 3}
SMOKE = {"batches": [1, 16], "steps": 2**8, "repeats": 1}


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options; ``--quick`` changes the defaults of the others, not their values."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", choices=ENV_NAMES, default=list(ENV_NAMES))
    parser.add_argument("--batches", nargs="+", type=int, help=f"default {FULL['batches']}")
    parser.add_argument(
        "--steps",
        type=int,
        help=f"environment steps per timed run, default 2^21 (batch x scan length, the scan "
        f"length kept in [{MIN_SCAN_STEPS}, {MAX_SCAN_STEPS}]; gymnasium's Python loop makes "
        f"at most {MAX_PYTHON_STEPS} calls)",
    )
    parser.add_argument("--repeats", type=int, help="timed runs, median kept; default 5")
    parser.add_argument("--unroll", type=int, default=1, help="lax.scan unroll (every JAX row)")
    parser.add_argument("--no-gymnasium", action="store_true", help="skip gymnasium's rows")
    parser.add_argument("--quick", action="store_true", help=f"small: defaults {QUICK}")
    parser.add_argument("--smoke", action="store_true", help=f"tiny: defaults {SMOKE}")
    parser.add_argument("--out", type=Path, help="write results to a new .json or .csv file")
    args = parser.parse_args(argv)
    defaults = SMOKE if args.smoke else QUICK if args.quick else FULL
    for name, default in defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, default)
    if args.out is not None:
        if args.out.suffix not in (".json", ".csv"):
            parser.error(f"--out must end in .json or .csv, got {args.out}")
        if args.out.exists():
            parser.error(f"--out {args.out} exists; refusing to overwrite it")
    if min(args.batches) < 1 or args.steps < 1 or args.repeats < 1 or args.unroll < 1:
        parser.error("--batches, --steps, --repeats and --unroll must be >= 1")
    return args


def main(argv: Sequence[str] | None = None) -> None:
    """Runs the benchmark, prints the table and the ratios, writes ``--out`` if asked."""
    args = parse_args(argv)
    why_not = gymnax_missing()
    if why_not is not None:
        print(f"gymnax is not importable ({why_not}): skipping its rows.", file=sys.stderr)
        print("  to install it, see benchmarks/README.md", file=sys.stderr)
    info = machine()
    print(
        f"{info['cpu']}, {info['nproc']} cpus, jax {info['jax']} ({info['jax_backend']}), "
        f"gymnax {info['gymnax']}, gymnasium {info['gymnasium']}, load {info['load_average']}"
    )
    print(HEADER)
    results = run(args, with_gymnax=why_not is None)
    print("\nmedians (M steps/s):\n" + HEADER)
    print("\n".join(format_row(r) for r in results))
    print("\nratios (per-env cost = shared steps/s over per-env steps/s):")
    print(format_ratios(ratios(results)))
    print(f"load average at the end: {os.getloadavg()}")
    if args.out is not None:
        write_out(args.out, args, results)


if __name__ == "__main__":
    main()
