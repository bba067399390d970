"""The tests marked ``two_devices`` pass on two CPU devices, in a child pytest run whose
jax has them (``conftest.py``): the rest of the suite runs on one device, faster."""

import os
import pathlib
import subprocess
import sys

from conftest import TWO_DEVICES_VARIABLE

HERE = os.path.dirname(os.path.abspath(__file__))
# The modules holding ``two_devices`` tests (the child collects only these).
MODULES = ("test_evaluate.py", "test_audit.py", "test_runner.py")


def test_the_two_device_tests_pass_on_two_cpu_devices():
    command = [sys.executable, "-m", "pytest", "-q", "-n0", "-p", "no:cacheprovider",
               "-m", "two_devices", *(os.path.join(HERE, m) for m in MODULES)]  # fmt: skip
    env = {**os.environ, TWO_DEVICES_VARIABLE: "1"}
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)
    summary = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "skipped" not in summary and " 11 passed" in f" {summary}", summary


def test_every_module_with_two_device_tests_is_run_by_the_child():
    marked = {
        path.name
        for path in pathlib.Path(HERE).glob("*.py")
        if "@pytest.mark.two_devices" in path.read_text().split()
    }
    assert marked == set(MODULES)
