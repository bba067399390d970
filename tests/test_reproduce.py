"""reproduce.py --quick: files written, no silent overwrite, resume skipping finished stages."""

import json
import os

import pytest

import reproduce

ALGOS = ["--algos", "asap", "dqn"]  # one linear and one deep agent keep the test short


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduction") / "out"
    assert reproduce.main(["--quick", *ALGOS, "--out", str(out)]) == 0
    return out


def test_quick_writes_runs_sweeps_figure_and_report(quick):
    expected = ["reproduce.json", "timings.json", "REPORT.md", "figures/partition.png",
                "runs/asap/evaluation.json", "runs/dqn/evaluation.json",
                "sweeps/linear/summary.md", "sweeps/deep/summary.md",
                "sweeps/deep/CartPole_length.png",
                "sweeps/deep/Acrobot_link_mass_1.png"]  # fmt: skip
    for path in expected:
        assert (quick / path).exists(), path
    assert not (quick / "runs" / "rodqn").exists()  # only the agents asked for
    report = (quick / "REPORT.md").read_text()
    for heading in ["nominal models", "Sweep, linear agents", "Sweep, deep agents", "Wall time"]:
        assert heading in report
    assert "| asap | CartPole |" in report and "| dqn | Acrobot |" in report
    timings = json.loads((quick / "timings.json").read_text())
    assert set(timings) == {"train asap", "train dqn", "sweep linear", "sweep deep",
                            "partition figure"}  # fmt: skip


def test_refuses_to_overwrite_or_to_resume_another_plan(quick, capsys):
    before = os.path.getmtime(quick / "REPORT.md")
    assert reproduce.main(["--quick", *ALGOS, "--out", str(quick)]) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert reproduce.main(["--quick", "--algos", "asap", "--out", str(quick), "--resume"]) == 2
    assert "plan" in capsys.readouterr().err
    assert os.path.getmtime(quick / "REPORT.md") == before


def test_resume_skips_finished_stages_and_continues_an_interrupted_run(quick, capsys):
    os.remove(quick / "runs" / "asap" / "evaluation.json")  # as if killed before its end
    (quick / "figures" / "partition.png").unlink()
    assert reproduce.main(["--quick", *ALGOS, "--out", str(quick), "--resume"]) == 0
    printed = capsys.readouterr().out
    for stage in ["train dqn", "sweep linear", "sweep deep"]:
        assert f"== {stage}: finished before, skipped" in printed
    assert "--resume" in next(line for line in printed.splitlines() if "train.py" in line)
    assert (quick / "runs" / "asap" / "evaluation.json").exists()
    assert (quick / "figures" / "partition.png").exists()


def test_the_main_job_trains_on_train_py_defaults_and_the_paper_agents_on_the_budget():
    plan = reproduce.make_plan(reproduce.parse_args([]))
    assert plan["algos"][-1] == "dr-worst"
    assert plan["train"]["dr-worst"] == ["--algo", "dr-worst", "--seeds", "5",
                                         "--eval-episodes", "100"]  # fmt: skip
    for algo in ("dqn", "odqn", "rodqn", "dr", "soft-robust"):
        assert plan["train"][algo][4:8] == ["--total-episodes", "none", "--max-steps", "150000"]
    quick = reproduce.make_plan(reproduce.parse_args(["--quick"]))
    assert quick["train"]["dr-worst"][4:] == quick["train"]["dqn"][4:]  # tiny budgets too
