"""Bad input on the command lines: one exit status for all of it (argparse's 2), a message
that names the bad value, checks before the announcement, and nothing written."""

import pytest

import eval_sweep
import hparam_search
import train
from robust_options import config as cfg
from robust_options.envs import specs


def exit_status(main, argv) -> int:
    """``main(argv)``'s exit status, whether returned or raised (argparse raises)."""
    try:
        return main(argv)
    except SystemExit as exit:
        return exit.code


SEARCH = ["--space", "learning_rate=1e-3"]


@pytest.mark.parametrize(
    "main, argv, named",
    [
        (train.main, ["--algo", "dqnn"], "'dqnn'"),
        (train.main, ["--algo", "asap", "--seeds", "0"], "--seeds must be >= 1, got 0"),
        (train.main, ["--algo", "dqn", "--max-steps", "0"], "max_steps"),
        (train.main, ["--plugins", "no_such_plugin_xyz"], "'no_such_plugin_xyz'"),
        (
            train.main,
            ["--algo", "odqn", "--uncertainty", "CartPole:length=0.5~5"],
            "CartPole:length=0.5~5",
        ),
        (train.main, ["--uncertainty", "CartPole:length=5:0.5:10"], "length=5:0.5:10"),
        (eval_sweep.main, ["{out}/no-such-run"], "no-such-run"),
        (eval_sweep.main, ["{out}/no-such-run", "--episodes", "0"], "--episodes must be >= 1"),
        (hparam_search.main, [*SEARCH, "--grid", "CartPole:length=5:0.5:10"], "length=5:0.5:10"),
        (hparam_search.main, ["--space", "no_such_field=1"], "no_such_field"),
        (hparam_search.main, [*SEARCH, "--plugins", "no/such.py"], "no/such.py"),
    ],
)
def test_every_bad_input_exits_with_one_status_naming_it_and_writes_nothing(
    main, argv, named, tmp_path, capsys
):
    out = tmp_path / "out"
    argv = [a.format(out=tmp_path) for a in argv]
    assert exit_status(main, [*argv, "--out", str(out)]) == cfg.BAD_INPUT == 2
    assert named in capsys.readouterr().err
    assert not out.exists()


def test_a_resume_of_a_directory_without_a_run_is_refused_before_the_announcement(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    for out in (empty, tmp_path / "missing"):
        assert train.main(["--out", str(out), "--resume"]) == cfg.BAD_INPUT
        said = capsys.readouterr()
        assert f"cannot resume {out}: {out / 'config.json'} does not exist" in said.err
        assert "training" not in said.out
    assert list(empty.iterdir()) == [] and not (tmp_path / "missing").exists()


def test_a_fresh_run_into_a_directory_that_holds_output_is_refused_before_the_announcement(
    tmp_path, capsys
):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert train.main(["--algo", "asap", "--out", str(out)]) == cfg.BAD_INPUT
    said = capsys.readouterr()
    assert "already holds a run; pass --resume" in said.err and "training" not in said.out
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    assert (out / "notes.txt").read_text() == "mine"


def test_a_descending_or_empty_range_of_a_grid_is_refused_as_an_inverted_box_is():
    with pytest.raises(ValueError, match="length=5:0.5:10 runs from high to low: write "):
        specs.parse_spec("CartPole:length=5:0.5:10")
    with pytest.raises(ValueError, match="length=2:2:3 has low = high: write length=2 for"):
        specs.parse_spec("CartPole:length=2:2:3")
    with pytest.raises(ValueError, match=r"low < high, got \[5.0, 0.5\]"):
        specs.box_from_spec("CartPole:length=5~0.5")
    _, axes = specs.parse_spec("CartPole:length=0.5:5:3,masspole=0.2/0.1")  # a list: any order
    assert axes["length"].tolist() == [0.5, 2.75, 5.0] and axes["masspole"].tolist() == [0.2, 0.1]
