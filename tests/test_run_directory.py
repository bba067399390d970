"""Run directories of real agents (``train.py``): resume through orbax, the uncertainty sets
they save, and the refusal of directories written in another format."""

import csv
import dataclasses
import functools
import json
import os
import re
import shutil

import chex
import jax
import numpy as np
import pytest
from conftest import random_batch

import train
from robust_options import algorithms, qlearning, runner
from robust_options.checkpoint import Checkpoints
from robust_options.envs.sets import load as load_set
from robust_options.qlearning import targets

# Tiny runs of two chunks each (2 seeds, no final evaluation).
FLAGS = {
    "rodqn": "--algo rodqn --tasks CartPole --max-steps 200 --chunk-steps 100 --num-models 2 "
    "--buffer-size 128 --batch-size 8 --learning-starts 50 --exploration-steps 100 "
    "--hidden-size 16",
    "asap": "--algo asap --max-steps 400 --chunk-steps 200",
    "robust-asap": "--algo robust-asap --max-steps 400 --chunk-steps 200",
    "ropi": "--algo ropi --num-envs 2 --rollout-steps 20 --max-steps 80 --chunk-steps 40",
}


def argv(algo, out, *extra):
    return [*FLAGS[algo].split(), "--seeds", "2", "--eval-episodes", "0", "--out", str(out), *extra]


def trained(algo, out, *extra):
    """``train.py``'s run of ``algo`` into ``out``; the ``Algorithm`` it ran."""
    family, algorithm = algorithms.family_of(algo), []

    def make_train(config, axis_name=None):
        algorithm.append(family.make_train(config, axis_name))
        return algorithm[-1]

    spy = dataclasses.replace(family, make_train=make_train)
    with pytest.MonkeyPatch.context() as patch:
        patch.setitem(algorithms.FAMILIES, family.name, spy)
        assert train.main(argv(algo, out, *extra)) == 0
    return algorithm[0]


@pytest.fixture(scope="module")
def run_of(tmp_path_factory):
    """``run_of(algo) -> (run directory, Algorithm)``: each algo trained once for the module."""
    runs = {}

    def run(algo):
        if algo not in runs:
            out = tmp_path_factory.mktemp("runs") / algo
            runs[algo] = out, trained(algo, out)
        return runs[algo]

    return run


def plain(tree):
    """``tree`` with typed PRNG keys as their raw data, for exact comparisons."""
    is_key = lambda x: jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
    return jax.tree.map(lambda x: jax.random.key_data(x) if is_key(x) else x, tree)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def killed_copy(whole, killed):
    """A copy of the two-chunk run ``whole`` as if killed during chunk 2: chunk 1's
    checkpoint and metrics are all that is left."""
    shutil.copytree(whole, killed)
    shutil.rmtree(killed / "checkpoints" / "2")
    rows = read_csv(whole / "metrics.csv")
    with open(killed / "metrics.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(r for r in rows if r["chunk"] == "1")
    return killed


def test_resume_reads_the_saved_flags_and_refuses_a_contradicting_one_by_name(
    run_of, tmp_path, capsys
):
    """The run was trained with a dozen non-default flags; ``--out DIR --resume`` alone
    continues it to the uninterrupted state, an agreeing flag is accepted, and a
    contradicting one is refused by name with nothing written."""
    whole, _ = run_of("rodqn")
    killed = killed_copy(whole, tmp_path / "killed")
    assert train.main(["--out", str(killed), "--resume", "--eval-episodes", "0"]) == 0
    _, resumed, _ = algorithms.restore(killed)
    _, expected, _ = algorithms.restore(whole)
    chex.assert_trees_all_equal(plain(resumed), plain(expected))
    again = killed_copy(whole, tmp_path / "again")
    before = snapshot(again)
    capsys.readouterr()
    argv = ["--out", str(again), "--resume", "--hidden-size", "32", "--eval-episodes", "0"]
    assert train.main(argv) == 2  # bad input (config.BAD_INPUT)
    assert "hidden_size: saved 16, given 32" in capsys.readouterr().err
    assert snapshot(again) == before
    agreeing = ["--out", str(again), "--resume", "--hidden-size", "16", "--seeds", "2"]
    assert train.main([*agreeing, "--eval-episodes", "0"]) == 0


@pytest.mark.parametrize("algo", ["rodqn", "asap"])
def test_a_killed_run_resumes_through_orbax_to_the_uninterrupted_state(
    algo, run_of, tmp_path, capsys
):
    whole, _ = run_of(algo)
    killed = killed_copy(whole, tmp_path / "killed")
    rows = read_csv(whole / "metrics.csv")
    capsys.readouterr()
    trained(algo, killed, "--resume")
    lines = capsys.readouterr().out.splitlines()
    assert f"resumed {killed} after chunk 1/2" in lines
    assert [line.split("]")[0] for line in lines if line.startswith("[chunk")] == ["[chunk 2/2"]
    _, resumed, _ = algorithms.restore(killed)
    _, expected, _ = algorithms.restore(whole)
    chex.assert_trees_all_equal(plain(resumed), plain(expected))  # bit for bit
    assert read_csv(killed / "metrics.csv") == rows
    # The resume did continue from chunk 1's state: that state is not the final one.
    checkpoints = Checkpoints(whole / "checkpoints")
    try:
        halfway = checkpoints.restore(1, resumed)
    finally:
        checkpoints.close()
    changed = jax.tree.map(lambda a, b: bool(np.any(a != b)), plain(halfway), plain(resumed))
    assert any(jax.tree.leaves(changed))


def saved_sets(out):
    folder = out / "uncertainty"
    return {name[: -len(".json")]: load_set(folder / name) for name in os.listdir(folder)}


def assert_same_set(got, want):
    """Exactly the same models, nominal and provenance (as JSON holds them)."""
    as_json = lambda u: json.loads(json.dumps(u.to_dict()))
    assert as_json(got) == as_json(want)
    chex.assert_trees_all_equal(got.params, want.params)


def constants_of(trainer):
    """The float32 arrays one seed's ``run_chunk`` closes over (the sets it steps, say)."""
    state = jax.eval_shape(trainer.start, jax.random.key(0))
    consts = jax.make_jaxpr(trainer.run_chunk)(state).consts
    return [np.asarray(c) for c in consts if getattr(c, "dtype", None) == np.float32]


@pytest.mark.parametrize("algo", ["rodqn", "robust-asap", "ropi"])
def test_the_saved_uncertainty_sets_are_the_ones_the_run_trained_on(algo, run_of):
    out, algorithm = run_of(algo)
    saved = saved_sets(out)
    assert set(saved) == set(algorithm.tasks)
    restored, state, _ = algorithms.restore(out)
    consts = constants_of(algorithm)  # the run's own chunk, as it was compiled
    for task, model_set in saved.items():
        assert_same_set(model_set, algorithm.sets[task])  # the run's own trainer
        assert_same_set(model_set, restored.sets[task])  # what restore rebuilds
        for name, values in model_set.values.items():  # the models its chunks step
            want = values.astype(np.float32)
            found = [c for c in consts if c.shape == want.shape and np.array_equal(c, want)]
            assert found, (task, name, want, [c.shape for c in consts])
    if algo == "rodqn":  # the agent that ran, and its robust target on the saved models
        sets = [saved[t] for t in algorithm.tasks]
        agent = algorithm.run_chunk.__self__
        assert isinstance(agent, qlearning.DQN)
        for mine, model_set in zip(agent.agent.uncertainty, sets, strict=True):
            assert_same_set(mine, model_set)
        params = jax.tree.map(lambda x: x[0], state.params)
        batch = random_batch(agent, jax.random.key(0), 16)

        def target(a):
            hp = a.config.hyperparams()
            y = jax.jit(functools.partial(targets.td_target, a.agent), static_argnums=1)
            return np.asarray(y(params, 0, batch, hp, None))

        np.testing.assert_array_equal(
            target(agent), target(qlearning.make_dqn(algorithm.config, sets))
        )


def test_a_set_given_on_the_command_line_is_the_one_saved_and_trained_on(tmp_path):
    out = tmp_path / "spec"
    algorithm = trained("rodqn", out, "--uncertainty", "CartPole:length=1/2.5/4")
    (model_set,) = saved_sets(out).values()
    assert model_set.values["length"].tolist() == [0.5, 1.0, 2.5, 4.0]  # the nominal first
    assert model_set.provenance == {"kind": "spec", "spec": "CartPole:length=1/2.5/4",
                                    "nominal_included": True}  # fmt: skip
    assert_same_set(model_set, algorithm.sets["CartPole"])
    want = model_set.values["length"].astype(np.float32)
    assert any(c.shape == want.shape and np.array_equal(c, want) for c in constants_of(algorithm))
    restored, _, _ = algorithms.restore(out)
    assert_same_set(model_set, restored.sets["CartPole"])


@pytest.mark.parametrize(
    "spec, message",
    [
        ("CartPole:length=-1/2", "length must be > 0"),
        ("CartPole:lenght=1/2", "no traced field 'lenght'"),
        ("Acrobot:link_mass_1=2/3", "a set of one of \\('CartPole',\\)"),
        ("CartPole:length=1:2", "cannot read the values"),
    ],
)
def test_a_bad_set_on_the_command_line_fails_before_any_work(spec, message, tmp_path, capsys):
    out = tmp_path / "never"
    assert train.main(argv("rodqn", out, "--uncertainty", spec)) == 2
    assert re.search(message, capsys.readouterr().err)
    assert not out.exists()


def snapshot(folder):
    """Every file under ``folder``: its bytes and modification time."""
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(root, name)
            with open(path, "rb") as f:
                out[os.path.relpath(path, folder)] = (f.read(), os.stat(path).st_mtime_ns)
    return out


@pytest.mark.parametrize(
    "found, version",
    [
        (None, "robust-options 0.1: no 'format' key"),
        (3, "robust-options 0.1: hyperparameters as a dict or step sizes"),
        (runner.FORMAT_VERSION + 1, "a newer"),
    ],
)
def test_a_run_directory_of_another_format_is_refused_and_left_as_it_was(
    found, version, run_of, tmp_path, capsys
):
    """Format 1 (robust-options 0.1) wrote no ``format`` key; format 3 an older state (no
    reader of older formats: refused in one line, naming its version); 5 is a future one."""
    out, _ = run_of("asap")
    old = tmp_path / "old"
    shutil.copytree(out, old)
    record = json.loads((old / "config.json").read_text())
    assert record.pop("format") == runner.FORMAT_VERSION
    if found is not None:
        record["format"] = found
    (old / "config.json").write_text(json.dumps(record, indent=2))
    before = snapshot(old)
    number = 1 if found is None else found
    now = runner.FORMAT_VERSION
    message = rf"format {number} \({version}.*\); this version reads format {now}: retrain it"
    with pytest.raises(ValueError, match=message):
        algorithms.restore(old)
    with pytest.raises(ValueError, match=message):
        algorithms.read_record(old)
    capsys.readouterr()
    assert train.main(argv("asap", old, "--resume")) == 2
    err = capsys.readouterr().err
    assert f"run-directory format {number} ({version}" in err
    assert f"reads format {now}" in err
    assert snapshot(old) == before  # nothing written, moved or removed
