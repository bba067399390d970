"""Every script of benchmarks/ and experiments/ (and the top-level ones) runs: its --smoke.

Each runs in a subprocess from the repository root, sharing the suite's compilation cache
(``conftest.py``) so that scripts training the same tiny run compile it once. The slowest
are skipped unless ``SLOW_SMOKE=1``; a script whose optional library is missing says so
and is skipped.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SLOW = pytest.mark.skipif(
    not os.environ.get("SLOW_SMOKE"), reason="slow smoke run: set SLOW_SMOKE=1 to run it"
)

# script -> its arguments (a smoke flag, or tiny flags where the script has none).
SCRIPTS = {
    "benchmarks/audit.py": ["--smoke"],
    "benchmarks/env_throughput.py": ["--smoke"],
    "benchmarks/evaluate_queue.py": ["--smoke"],
    "benchmarks/episode_budget.py": ["--smoke"],
    "benchmarks/paper_budget.py": ["--smoke"],
    "benchmarks/rejax_dqn.py": ["--smoke"],
    "benchmarks/replay_buffer.py": ["--smoke"],
    "benchmarks/sweep_eval.py": ["--smoke"],
    "benchmarks/dqn_update.py": ["--smoke"],
    "benchmarks/ac_update.py": ["--smoke"],
    "benchmarks/rejax_ppo.py": ["--smoke"],
    "benchmarks/training_throughput.py": ["--smoke"],
    "benchmarks/seed_split.py": ["--smoke"],
    "benchmarks/update_interval.py": ["--smoke"],
    "benchmarks/vmapped_configs.py": ["--smoke"],
    "benchmarks/linear_cartpole.py": ["--smoke"],
    "benchmarks/linear_step.py": ["--smoke"],
    "experiments/adversary_rollouts.py": ["--smoke"],
    "experiments/oracle.py": ["--smoke", "--out", "{tmp}/oracle.json"],
    "experiments/q_diagnostics.py": ["--smoke"],
    "experiments/reference_check.py": ["--smoke"],
    "experiments/rodqn_sets.py": ["--smoke"],
    "eval_sweep.py": ["--smoke"],
    "hparam_search.py": [
        "--algo=dqn",
        "--space",
        "learning_rate=1e-3",
        "--method=grid",
        "--seeds=1",
        "--episodes=2",
        "--total-episodes=none",
        "--max-steps=200",
        "--chunk-steps=100",
        "--learning-starts=50",
        "--buffer-size=200",
        "--batch-size=8",
        "--hidden-size=16",
        "--out={tmp}/search",
    ],
    "reproduce.py": ["--quick", "--algos", "dqn", "--out", "{tmp}/reproduction"],
}
SLOW_SCRIPTS = {
    "benchmarks/audit.py",  # tests/test_audit.py audits saved and hand-made policies
    "benchmarks/episode_budget.py",
    "benchmarks/vmapped_configs.py",
    "benchmarks/dqn_update.py",
    "benchmarks/ac_update.py",  # tests/test_actor_critic.py runs the iterations it times
    "reproduce.py",  # tests/test_reproduce.py runs it in the suite
    "hparam_search.py",  # tests/test_hparam_search.py runs its command line in the suite
    "benchmarks/linear_cartpole.py",  # the linear agents train in tests/test_linear_*.py
    "benchmarks/linear_step.py",
    "benchmarks/paper_budget.py",  # the same tiny run as the experiments, trained again
    "benchmarks/sweep_eval.py",  # eval_sweep.py --smoke sweeps the same way
    "benchmarks/update_interval.py",  # seed_split.py --smoke trains the same split chunks
    "experiments/reference_check.py",  # tests/test_reference_check.py runs its command line
    # The benchmarks time code the suite tests; each compiles its own runs (10-25 s).
    "benchmarks/env_throughput.py",
    "benchmarks/training_throughput.py",
    "benchmarks/seed_split.py",
    "benchmarks/evaluate_queue.py",
    "benchmarks/rejax_dqn.py",
    "benchmarks/rejax_ppo.py",
    "benchmarks/replay_buffer.py",
    "experiments/adversary_rollouts.py",  # tests/test_deep_adversary.py runs the adversary
    "experiments/q_diagnostics.py",
    "experiments/rodqn_sets.py",
}
HELPERS = {"experiments/deep_runs.py"}  # imported by the experiments, no command line
# What a script prints when it leaves out rejax or flashbax (reported as a skip; gymnax's
# rows are only a part of env_throughput.py, which passes without them).
SKIPPED_LIBRARY = ("rejax skipped:", "flashbax is not installed")


def test_every_script_is_smoke_tested():
    found = {str(p.relative_to(ROOT)) for d in ("benchmarks", "experiments") for p in
             (ROOT / d).glob("*.py")}  # fmt: skip
    assert found - HELPERS == {s for s in SCRIPTS if "/" in s}


@pytest.mark.parametrize(
    "script", [pytest.param(s, marks=SLOW) if s in SLOW_SCRIPTS else s for s in SCRIPTS]
)
def test_script_runs(script, tmp_path):
    args = [a.format(tmp=tmp_path) for a in SCRIPTS[script]]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, str(ROOT / script), *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    output = done.stdout + done.stderr
    assert done.returncode == 0, f"{script} {' '.join(args)} failed:\n{output[-4000:]}"
    skipped = [line for line in output.splitlines() if line.startswith(SKIPPED_LIBRARY)]
    if skipped:
        pytest.skip(f"{script} ran without an optional library: {skipped[0]}")
