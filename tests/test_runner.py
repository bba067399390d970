"""The training driver: run directories, resume equals uninterrupted, non-finite losses."""

import csv
import json
import os
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import KillAfter

from robust_options import algorithms, runner
from robust_options.algorithm import Algorithm
from robust_options.devices import seed_groups
from robust_options.envs.sets import paper_set
from robust_options.staged import refuse_existing, staged_output


def toy_trainer(num_chunks=6, nan_at=None):
    """A random walk per seed; ``loss`` turns NaN in chunk ``nan_at`` for odd-keyed seeds."""

    def init(key):
        return {"key": key, "x": jax.random.normal(key), "chunk": jnp.int32(0)}

    def run_chunk(state):
        key, sub = jax.random.split(state["key"])
        x = state["x"] + jax.random.normal(sub)
        chunk = state["chunk"] + 1
        loss = x**2
        if nan_at is not None:
            loss = jnp.where((chunk == nan_at) & odd_key(state["key"]), jnp.nan, loss)
        metrics = {"env_steps": chunk * 100, "return": x, "loss": loss}
        metrics |= {"nonfinite_loss": ~jnp.isfinite(loss), "done": jnp.bool_(False)}
        return {"key": key, "x": x, "chunk": chunk}, metrics

    return toy(init, run_chunk, num_chunks)


def toy(init, run_chunk, num_chunks, tasks=()):
    """A :class:`~robust_options.algorithm.Algorithm` of ``tasks`` (their paper sets), no policy."""
    sets = {task: paper_set(task) for task in tasks}
    return Algorithm(None, sets, lambda key, hp: init(key), run_chunk, num_chunks, policy=None)


def odd_key(key):
    return jax.random.key_data(key)[0] % 2 == 1


RECORD = {"algo": "toy", "config": {"lr": 0.1}}


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_fresh_run_writes_config_metrics_curves_and_checkpoints(tmp_path, capsys):
    out = tmp_path / "run"
    state = runner.run(toy_trainer(), out, seed=0, num_seeds=3, record=RECORD)
    assert json.loads((out / "config.json").read_text()) == {
        "format": runner.FORMAT_VERSION,
        **RECORD,
    }
    rows = read_csv(out / "metrics.csv")
    assert len(rows) == 6 * 3 and {r["seed"] for r in rows} == {"0", "1", "2"}
    assert (out / "curves.png").stat().st_size > 0
    assert state["x"].shape == (3,) and len(set(np.asarray(state["x"]).tolist())) == 3
    assert "[chunk 6/6]" in capsys.readouterr().out


def test_refuses_to_overwrite_an_existing_run(tmp_path):
    out = tmp_path / "run"
    runner.run(toy_trainer(2), out, seed=0, num_seeds=1, record=RECORD)
    before = (out / "metrics.csv").read_text()
    with pytest.raises(FileExistsError, match="--resume.*--overwrite"):
        runner.run(toy_trainer(2), out, seed=1, num_seeds=1, record=RECORD)
    assert (out / "metrics.csv").read_text() == before
    runner.run(toy_trainer(2), out, seed=1, num_seeds=1, record=RECORD, overwrite=True)
    assert (out / "metrics.csv").read_text() != before


def test_resume_after_a_kill_equals_an_uninterrupted_run(tmp_path):
    whole = runner.run(toy_trainer(), tmp_path / "a", seed=4, num_seeds=2, record=RECORD)
    with pytest.raises(KeyboardInterrupt):
        runner.run(
            toy_trainer(), tmp_path / "b", seed=4, num_seeds=2, record=RECORD, log=KillAfter(3)
        )
    assert len(read_csv(tmp_path / "b" / "metrics.csv")) == 4 * 2  # killed while reporting chunk 4
    resumed = runner.run(
        toy_trainer(), tmp_path / "b", seed=4, num_seeds=2, record=RECORD, resume=True
    )
    np.testing.assert_array_equal(resumed["x"], whole["x"])
    assert read_csv(tmp_path / "a" / "metrics.csv") == read_csv(tmp_path / "b" / "metrics.csv")


def test_resume_with_a_different_config_is_refused(tmp_path):
    runner.run(toy_trainer(2), tmp_path / "r", seed=0, num_seeds=1, record=RECORD)
    other = {"algo": "toy", "config": {"lr": 0.2}}
    with pytest.raises(ValueError, match=r"config.lr: saved 0.1, given 0.2"):
        runner.run(toy_trainer(2), tmp_path / "r", seed=0, num_seeds=1, record=other, resume=True)
    with pytest.raises(FileNotFoundError, match="cannot resume"):
        runner.run(
            toy_trainer(2), tmp_path / "none", seed=0, num_seeds=1, record=RECORD, resume=True
        )


def test_non_finite_loss_stops_naming_seed_and_chunk_and_keeps_last_good_checkpoint(tmp_path):
    out = tmp_path / "nan"
    keys = jax.random.split(jax.random.key(0), 4)
    state = jax.vmap(toy_trainer().start)(keys)
    for _ in range(2):  # the keys the seeds hold when chunk 3 runs
        state, _ = jax.vmap(toy_trainer().run_chunk)(state)
    bad = np.flatnonzero(np.asarray(jax.vmap(odd_key)(state["key"]))).tolist()
    assert 0 < len(bad) < 4
    with pytest.raises(
        runner.NonFiniteLossError, match=rf"seed\(s\) \{bad}.* in chunk 3 \(env steps 300\)"
    ):
        runner.run(toy_trainer(nan_at=3), out, seed=0, num_seeds=4, record=RECORD)
    from robust_options.checkpoint import Checkpoints

    assert Checkpoints(out / "checkpoints").latest() == 2
    assert {r["chunk"] for r in read_csv(out / "metrics.csv")} == {"1", "2"}


def test_vector_metrics_get_one_column_per_label_and_done_stops_early(tmp_path):
    def init(key):
        return {"t": jnp.int32(0), "flag": jnp.bool_(False)}

    def run_chunk(state):
        t = state["t"] + 1
        metrics = {
            "env_steps": jnp.array([t * 10, t * 20]),
            "recent_return": jnp.array([t * 1.0, -t * 1.0]),
            "nonfinite_loss": jnp.bool_(False),
            "loss": jnp.float32(jnp.nan),  # no update yet: NaN is not an error here
            "done": t >= 2,
        }
        return {"t": t, "flag": state["flag"]}, metrics

    trainer = toy(init, run_chunk, num_chunks=5, tasks=("CartPole", "Acrobot"))
    state = runner.run(trainer, tmp_path / "v", seed=0, num_seeds=2, record=RECORD)
    rows = read_csv(tmp_path / "v" / "metrics.csv")
    assert [r["chunk"] for r in rows] == ["1", "1", "2", "2"]  # stopped once done
    assert {"recent_return/CartPole", "recent_return/Acrobot", "env_steps/Acrobot"} <= set(rows[0])
    assert float(rows[2]["recent_return/Acrobot"]) == -2.0
    assert np.all(np.asarray(state["t"]) == 2)


def test_nonfinite_loss_flag_is_what_stops_a_run(tmp_path):
    def run_chunk(state):
        metrics = {"loss": jnp.float32(1.0), "nonfinite_loss": state["t"] >= 1}
        metrics |= {"env_steps": state["t"] * 10, "done": jnp.bool_(False)}
        return {"t": state["t"] + 1}, metrics

    trainer = toy(lambda key: {"t": jnp.int32(0)}, run_chunk, num_chunks=4)
    with pytest.raises(runner.NonFiniteLossError, match=r"seed\(s\) \[0, 1\] in chunk 2"):
        runner.run(trainer, tmp_path / "f", seed=0, num_seeds=2, record=RECORD)


def test_a_chunk_without_the_required_metrics_is_refused_naming_them(tmp_path):
    def run_chunk(state):
        return {"t": state["t"] + 1}, {"loss": jnp.float32(1.0), "env_steps": state["t"]}

    trainer = toy(lambda key: {"t": jnp.int32(0)}, run_chunk, num_chunks=2)
    with pytest.raises(ValueError, match=r"lack \['nonfinite_loss', 'done'\]"):
        runner.run(trainer, tmp_path / "m", seed=0, num_seeds=1, record=RECORD)


def test_the_progress_line_spreads_large_finite_values_without_overflow():
    loss = np.array([1.0e33, 1.1e33, 0.9e33], np.float32)  # its float32 variance is inf
    with np.errstate(over="ignore"):
        assert not np.isfinite(np.var(loss))
    line = runner._progress(1, 2, {"loss": loss}, None)
    assert line == "[chunk 1/2] | loss 1e+33±8.2e+31"


def test_staged_output_appears_whole_or_not_at_all(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="midway"), staged_output(out, overwrite=False) as tmp:
        (Path(tmp) / "half.csv").write_text("a\n")
        raise RuntimeError("midway")
    assert os.listdir(tmp_path) == []  # neither out nor the staging directory
    with staged_output(out, overwrite=False) as staging:
        (Path(staging) / "a.csv").write_text("first\n")
        assert not out.exists()  # nothing in out until the block ends
    assert os.listdir(out) == ["a.csv"]


def test_staged_output_replaces_saved_output_only_when_told_and_only_when_complete(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("saved")
    refused = pytest.raises(FileExistsError, match="out exists; pass --overwrite")
    with refused, staged_output(out, overwrite=False):
        pytest.fail("the block runs only where out may be written")
    with pytest.raises(FileExistsError, match="^kept$"):
        refuse_existing(out, overwrite=False, refusal="kept")
    with pytest.raises(OSError, match="disk full"), staged_output(out, overwrite=True):
        raise OSError("disk full")
    assert (out / "mine.txt").read_text() == "saved"
    with staged_output(out, overwrite=True) as staging:
        (Path(staging) / "new.txt").write_text("new")
    assert os.listdir(out) == ["new.txt"] and sorted(os.listdir(tmp_path)) == ["out"]
    (tmp_path / "empty").mkdir()
    with staged_output(tmp_path / "empty", overwrite=False) as staging:  # an empty directory
        (Path(staging) / "x").write_text("")
    assert os.listdir(tmp_path / "empty") == ["x"]


def test_seed_groups_are_contiguous_balanced_and_of_two_seeds_at_least():
    assert seed_groups(5, 2) == (slice(0, 3), slice(3, 5))
    assert seed_groups(3, 2) == (slice(0, 3),)  # no group of one seed: another program
    for seeds in range(1, 8):
        for devices in range(1, 5):
            groups = seed_groups(seeds, devices)
            sizes = [g.stop - g.start for g in groups]
            assert len(groups) == max(1, min(seeds // 2, devices))
            assert max(sizes) - min(sizes) <= 1
            assert [i for g in groups for i in range(g.start, g.stop)] == list(range(seeds))
    with pytest.raises(ValueError, match="got 0 and 2"):
        seed_groups(0, 2)


@pytest.mark.two_devices
def test_seeds_split_over_two_devices_train_as_one_batch_and_resume(tmp_path):
    from conftest import SMALL_DEEP

    trainer = algorithms.make_train("dr", dict(SMALL_DEEP))
    one, two = jax.devices()[:1], jax.devices()[:2]
    run = lambda out, devices, **kw: runner.run(
        trainer, tmp_path / out, seed=3, num_seeds=4, record=RECORD, devices=devices, **kw
    )
    alone, split = run("one", one), run("two", two)  # seeds 0-1 on one device, 2-3 on the other
    assert read_csv(tmp_path / "one" / "metrics.csv") == read_csv(tmp_path / "two" / "metrics.csv")
    chex.assert_trees_all_equal(alone, split)
    assert split.step.devices() == {one[0]}  # gathered, in seed order
    with pytest.raises(KeyboardInterrupt):
        runner.run(toy_trainer(), tmp_path / "b", seed=4, num_seeds=5, record=RECORD,
                   devices=two, log=KillAfter(3))  # fmt: skip
    resumed = runner.run(
        toy_trainer(), tmp_path / "b", seed=4, num_seeds=5, record=RECORD, devices=two, resume=True
    )  # 3 + 2 seeds
    whole = runner.run(toy_trainer(), tmp_path / "a", seed=4, num_seeds=5, record=RECORD)
    np.testing.assert_array_equal(resumed["x"], whole["x"])
