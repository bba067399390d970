"""The linear robust agents take their set from the command line as the deep ones do: every
finite spec of the grammar, ``--uncertainty-kind``, ``--num-models`` and
``--uncertainty-seed``; the run saves it and its robust backup uses it; a box, another
task's set, or a set given to a non-robust agent is refused, naming it, with nothing written."""

import json

import pytest

import train
from robust_options import algorithms
from robust_options.envs import sets
from robust_options.linear import actor_critic, ropi
from robust_options.linear.family import LINEAR, ROPI

TINY = {
    "robust-asap": ["--algo", "robust-asap", "--max-steps", "50", "--chunk-steps", "50"],
    "ropi": [
        *["--algo", "ropi", "--num-envs", "2", "--rollout-steps", "10"],
        *["--max-steps", "20", "--chunk-steps", "20"],
    ],
}
RUN = ["--seeds", "1", "--eval-episodes", "0"]


def trained_on(monkeypatch, out, algo, *flags):
    """``train.py``'s tiny run of ``algo`` with ``flags`` into ``out``: the set handed to its
    ``make_train`` (the models its robust backup takes the minimum over)."""
    module = ropi if algo == "ropi" else actor_critic
    name = "make_ropi" if algo == "ropi" else "make_actor_critic"
    original, got = getattr(module, name), []

    def spy(config, uncertainty_set, env=None):
        got.append(uncertainty_set)
        return original(config, uncertainty_set, env)

    monkeypatch.setattr(module, name, spy)
    assert train.main([*TINY[algo], *flags, *RUN, "--out", str(out)]) == 0
    return got[0]


def saved(out):
    """The set and the config a run directory holds."""
    model_set = sets.load(out / "uncertainty" / "CartPole.json")
    return model_set, json.loads((out / "config.json").read_text())["config"]


def test_robust_asap_trains_saves_resumes_and_restores_the_set_its_command_line_names(
    monkeypatch, tmp_path, capsys
):
    out = tmp_path / "run"
    spec = "CartPole:length=0.5/0.6/0.7"
    used = trained_on(monkeypatch, out, "robust-asap", "--uncertainty", spec)
    assert list(used.values) == ["length"] and used.num_models == 3
    assert used.values["length"].tolist() == [0.5, 0.6, 0.7]
    model_set, config = saved(out)
    assert model_set.to_dict() == used.to_dict()
    assert config["uncertainty"] == [spec] and config["uncertainty_seed"] == 0
    restored, _, _ = algorithms.restore(out)  # what a sweep or an audit rebuilds
    assert restored.sets["CartPole"].to_dict() == used.to_dict()
    assert train.main(["--out", str(out), "--resume", "--eval-episodes", "0"]) == 0
    capsys.readouterr()
    other = ["--uncertainty", "CartPole:length=0.5/0.8"]
    assert train.main(["--out", str(out), "--resume", *other, "--eval-episodes", "0"]) == 2
    assert "uncertainty" in capsys.readouterr().err


def test_ropi_trains_on_a_saved_set_file_that_its_config_then_holds(monkeypatch, tmp_path):
    nominal = sets.paper_set("CartPole").nominal
    given = sets.from_values(nominal, length=[0.5, 1.5, 2.5])
    path = tmp_path / "set.json"
    given.save(path)
    out = tmp_path / "run"
    used = trained_on(monkeypatch, out, "ropi", "--uncertainty", f"CartPole={path}")
    path.unlink()  # the config holds the set itself, not the path
    assert used.to_dict() == given.to_dict()
    model_set, config = saved(out)
    assert model_set.to_dict() == given.to_dict()
    (inline,) = config["uncertainty"]
    assert inline.startswith("CartPole={") and str(path) not in inline
    assert algorithms.restore(out)[0].sets["CartPole"].to_dict() == given.to_dict()


@pytest.mark.parametrize("family, algo", [(LINEAR, "robust-asap"), (ROPI, "ropi")])
def test_kind_count_and_seed_make_the_set_and_the_defaults_are_the_papers(family, algo):
    def made(**overrides):
        return algorithms.make_train(algo, overrides).sets["CartPole"].to_dict()

    assert made() == sets.paper_set("CartPole", 0, 5).to_dict()  # as before these flags
    assert made(uncertainty_seed=3) == sets.paper_set("CartPole", 3, 5).to_dict()
    assert made(num_models=2) == sets.paper_set("CartPole", 0, 2).to_dict()
    assert made(uncertainty_kind="even", num_models=3) == sets.even_set("CartPole", 3).to_dict()


@pytest.mark.parametrize(
    "algo, flags, message",
    [
        ("robust-asap", ["--uncertainty", "CartPole:length=0.5~5"], "a finite set"),
        ("ropi", ["--uncertainty", "CartPole:length=0.5~5,masspole=0.05~0.5"], "a finite set"),
        ("robust-asap", ["--uncertainty", "Acrobot:link_mass_1=1/2"], "CartPole models"),
        ("ropi", ["--uncertainty", "CartPole:length=0.5:5"], "is not a valid set"),
        ("ropi", ["--uncertainty", "CartPole=no-such-set.json"], "cannot read the set file"),
        ("robust-asap", ["--uncertainty-kind", "grid"], "invalid choice: 'grid'"),
        ("robust-asap", ["--num-models", "0"], "num_models must be an integer >= 1"),
        ("asap", ["--uncertainty", "CartPole:length=0.5/0.6"], "non-robust"),
        ("misspecified", ["--num-models", "3"], "non-robust"),
        ("ropi", ["--no-robust", "--uncertainty-kind", "even"], "non-robust"),
    ],
)
def test_a_bad_or_unused_set_is_refused_naming_it_and_nothing_is_written(
    algo, flags, message, tmp_path, capsys
):
    out = tmp_path / "never"
    argv = [*TINY.get(algo, ["--algo", algo]), *flags, *RUN, "--out", str(out)]
    try:
        code = train.main(argv)
    except SystemExit as exit:  # argparse refuses a choice itself
        code = exit.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and flags[-1] in err
    assert not out.exists()
