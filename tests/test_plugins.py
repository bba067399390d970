"""Plugins by path: a task in a ``.py`` file outside the package trains, is swept after the
file moved (from the run's copy) and is searched; the refusals of plugins that cannot be
imported; the public names a task needs, and the README's snippets, run as written."""

import json
import re
import shutil
import sys
from pathlib import Path

import pytest

import eval_sweep
import hparam_search
import train
from robust_options import config as cfg
from robust_options import envs
from robust_options.envs import _params

ROOT = Path(__file__).resolve().parent.parent
NAME = "car_task"  # the plugin: examples/mountain_car.py, copied out of the repository
# test_custom_task.py's tiny run, sweep and search flag for flag (its plugin given by
# module name, this one by path): the same programs, so that the suite's compilation cache
# serves them to whichever of the two tests compiles them second.
TINY = [
    "--tasks", "MountainCar", "--total-episodes", "none", "--max-steps", "200",
    "--chunk-steps", "100", "--buffer-size", "256", "--batch-size", "8",
    "--learning-starts", "50", "--exploration-steps", "100", "--hidden-size", "16",
    "--seeds", "1",
]  # fmt: skip
TRAIN = [*TINY, "--algo", "dr-worst", "--eval-episodes", "2"]
SEARCH = [*TINY, "--algo", "dr", "--space", "learning_rate=1e-3", "--method", "grid",
          "--episodes", "2"]  # fmt: skip
SWEEP = ["--episodes", "2"]  # over the task's grid, 7 forces


def forget_plugin() -> None:
    """As in a fresh process: the plugin's module and its task are unknown."""
    sys.modules.pop(NAME, None)
    envs.REGISTRY.pop("MountainCar", None)
    envs.TASKS.pop("MountainCar", None)


@pytest.fixture(scope="module")
def moved(tmp_path_factory):
    """``(run, the plugin's new path)``: a run trained with ``--plugins a/car_task.py``
    (relative to the working directory), after which the file moved to ``b/``. The
    registries are restored in place at the end (every module holds the same dicts)."""
    registries = (envs.REGISTRY, envs.TASKS)
    before = [dict(r) for r in registries]
    forget_plugin()
    tmp = tmp_path_factory.mktemp("plugin")
    (tmp / "a").mkdir()
    shutil.copy(ROOT / "examples" / "mountain_car.py", tmp / "a" / f"{NAME}.py")
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(tmp)
        argv = [*TRAIN, "--plugins", f"a/{NAME}.py", "--out", "run"]
        assert train.main(argv) == 0
    (tmp / "a").rename(tmp / "b")
    yield tmp / "run", tmp / "b" / f"{NAME}.py"
    forget_plugin()
    for registry, contents in zip(registries, before, strict=True):
        registry.clear()
        registry.update(contents)


def test_a_plugin_by_path_trains_is_swept_from_the_runs_copy_and_is_searched(
    moved, tmp_path, capsys
):
    run, plugin = moved
    record = json.loads((run / "config.json").read_text())
    first = str(plugin.parent.parent / "a" / f"{NAME}.py")  # the path it trained from
    assert record["config"]["plugins"] == [first]
    sha = cfg.file_sha256(plugin)
    copy = f"plugins/{NAME}.py"
    assert record["plugin_files"] == [{"plugin": first, "sha256": sha, "copy": copy}]
    assert (run / copy).read_bytes() == plugin.read_bytes()

    forget_plugin()
    capsys.readouterr()
    assert eval_sweep.main([str(run), *SWEEP, "--out", str(tmp_path / "sweep")]) == 0
    said = capsys.readouterr().out
    assert f"{first} is gone: importing the run's copy {run / copy} (sha256 {sha})" in said
    assert len((tmp_path / "sweep" / "sweep.csv").read_text().splitlines()) == 1 + 7

    forget_plugin()
    search = tmp_path / "search"
    assert hparam_search.main([*SEARCH, "--plugins", str(plugin), "--out", str(search)]) == 0
    assert json.loads((search / "best_config.json").read_text())["plugins"] == [str(plugin)]


def test_a_resume_after_the_plugin_moved_imports_the_runs_copy(moved, tmp_path, capsys):
    run, _ = moved
    again = tmp_path / "run"
    shutil.copytree(run, again)
    forget_plugin()
    capsys.readouterr()
    assert train.main(["--out", str(again), "--resume", "--eval-episodes", "0"]) == 0
    assert "importing the run's copy" in capsys.readouterr().out


def test_a_copy_whose_hash_changed_is_refused_and_nothing_is_written(moved, tmp_path, capsys):
    run, _ = moved
    tampered = tmp_path / "run"
    shutil.copytree(run, tampered, ignore=shutil.ignore_patterns("checkpoints"))
    with open(tampered / "plugins" / f"{NAME}.py", "a") as f:
        f.write("print('not the code the run trained with')\n")
    forget_plugin()
    out = tmp_path / "sweep"
    assert eval_sweep.main([str(tampered), *SWEEP, "--out", str(out)]) == cfg.BAD_INPUT
    err = capsys.readouterr().err
    assert f"{tampered / 'plugins' / NAME}.py has changed" in err and "refused" in err
    assert NAME not in sys.modules and not out.exists()


def test_a_run_that_saved_a_module_name_is_swept_with_the_file_given(moved, tmp_path, capsys):
    """A run that saved the module name only (as runs did before plugins by path), whose
    module is not on the import path, is refused naming it, and sweeps with --plugins FILE."""
    run, plugin = moved
    old = tmp_path / "old"
    shutil.copytree(run, old, ignore=shutil.ignore_patterns("plugins"))
    record = json.loads((old / "config.json").read_text())
    record["config"]["plugins"] = [NAME]
    del record["plugin_files"]
    (old / "config.json").write_text(json.dumps(record))
    forget_plugin()
    assert eval_sweep.main([str(old), *SWEEP, "--out", str(tmp_path / "no")]) == cfg.BAD_INPUT
    err = capsys.readouterr().err
    assert f"cannot import {NAME!r}: no module of that name is on the import path" in err
    out = tmp_path / "sweep"
    assert eval_sweep.main([str(old), "--plugins", str(plugin), *SWEEP, "--out", str(out)]) == 0
    assert (out / "summary.md").exists()


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--grid", "MountainCar:force=0.0013:0.0007:3"], "write force=0.0007:0.0013:3"),
        (["--attack", "MountainCar:force=0.0013~0.0007"], "low < high, got [0.0013, 0.0007]"),
    ],
)
def test_a_descending_grid_is_refused_as_an_inverted_box_is(
    moved, tmp_path, capsys, flags, message
):
    run, _ = moved
    forget_plugin()
    out = tmp_path / "out"
    assert eval_sweep.main([str(run), *flags, "--out", str(out)]) == cfg.BAD_INPUT
    assert message in capsys.readouterr().err and not out.exists()


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """``tmp_path`` as the working directory; the plugins imported from it are forgotten."""
    monkeypatch.chdir(tmp_path)
    before = set(sys.modules)
    yield tmp_path
    for name in {p.stem for p in tmp_path.glob("*.py")} - before:
        sys.modules.pop(name, None)


def test_an_unimportable_plugin_is_refused_by_name_saying_what_was_tried(workdir):
    with pytest.raises(ValueError) as refused:
        cfg.import_plugin("no_such_plugin_xyz")
    said = str(refused.value)
    assert "cannot import 'no_such_plugin_xyz': no module of that name" in said
    assert f"no file {workdir / 'no_such_plugin_xyz.py'}" in said
    with pytest.raises(ValueError, match=r"No such file or directory: .*sub/none\.py"):
        cfg.import_plugin("sub/none.py")
    (workdir / "broken.py").write_text("import no_such_dependency_xyz\n")
    with pytest.raises(ValueError, match=r"broken\.py raised ModuleNotFoundError: .*dependency"):
        cfg.import_plugin("broken.py")
    assert "broken" not in sys.modules
    (workdir / "json.py").write_text("X = 1\n")
    with pytest.raises(ValueError, match="as module 'json': a module of that name is imported"):
        cfg.import_plugin("json.py")


def test_a_module_name_not_on_the_path_is_found_as_a_file_in_the_working_directory(workdir):
    (workdir / "mine.py").write_text("VALUE = 7\n")
    assert cfg.import_plugin("mine") == str(workdir / "mine.py")
    assert sys.modules["mine"].VALUE == 7
    assert cfg.import_plugin("./mine.py") == str(workdir / "mine.py")  # imported once


def test_params_dataclass_and_param_are_public():
    assert envs.params_dataclass is _params.params_dataclass and envs.param is _params.param

    @envs.params_dataclass
    class SpringParams:
        stiffness: float = envs.param(1.0, check="positive", doc="spring constant [N/m]")

    with pytest.raises(ValueError, match="stiffness"):
        SpringParams(stiffness=-1.0)


def test_the_readme_python_snippets_run_as_written():
    """Every ``python`` block of README.md, in order, in one namespace (from an env to a
    robust target)."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert any("robust_target" in b for b in blocks)
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, "README.md", "exec"), namespace)
