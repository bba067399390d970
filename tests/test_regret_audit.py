"""The audit by regret (``eval_sweep.py --attack BOX --reference-run REF``): the regret it
reports recomputed by hand, zero against the run itself, its pick the model of largest
regret rather than of lowest return, and the CLI's files and refusals."""

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eval_sweep
import train
from robust_options import algorithms, audit, envs, stats
from robust_options.algorithm import Algorithm, told
from robust_options.audit import protocol
from robust_options.envs import boxes, sets
from robust_options.evaluate import evaluate_episodes

BOX = boxes.paper_box("CartPole")  # length 0.5-5 m
SMALL = dict(budget=32, search_episodes=4, validation_episodes=6, final_episodes=6,
             fresh_episodes=16)  # fmt: skip


def feedback_run(gains, privileged=False, task="CartPole"):
    """A fake run whose seeds are linear feedback policies (gains on theta_dot, x_dot, x);
    ``privileged``: told the model, the gain on theta_dot scaled by the pole's half-length
    (a policy as ``universal``'s, :func:`~robust_options.algorithm.told`)."""

    def policy(state, index):
        del index
        act = lambda obs, scale: obs[2] + scale * state @ obs[jnp.array([3, 1, 0])] > 0
        if privileged:
            scale = lambda p: jnp.array([p.length, 1.0, 1.0])
            return told(lambda key, obs, p: act(obs, scale(p)).astype(jnp.int32))
        return lambda key, obs: act(obs, 1.0).astype(jnp.int32)

    model_sets = {task: sets.paper_set(task)}
    fake = Algorithm(None, model_sets, lambda k, hp: None, lambda s: (s, {}), 1, policy=policy)
    return fake, jnp.asarray(gains, jnp.float32)


AGENT = [[0.3, 0.2, 0.0], [0.05, 0.1, 0.05]]
REFERENCE = [[0.4, 0.3, 0.1], [0.8, 0.5, 0.1], [0.2, 0.4, 0.2]]  # 3 seeds against the agent's 2


def by_hand(algorithm):
    """``f(gains, values, keys) -> (models, episodes)``: the returns of the seed of
    ``gains`` at ``values`` (``(models, 1)`` lengths), straight from
    :func:`~robust_options.evaluate.evaluate_episodes` (jitted)."""
    env = envs.make("CartPole")
    run = lambda g, v, k: evaluate_episodes(env, algorithm.policy(g, 0), BOX.params_at(v), k)
    jitted = jax.jit(run)
    return lambda g, v, k: np.asarray(jitted(g, jnp.asarray(v), k)[0], np.float64)


def test_the_regret_reported_is_the_references_fresh_return_minus_the_agents():
    algorithm, state = feedback_run(AGENT)
    ref_built, ref_state = feedback_run(REFERENCE, privileged=True)
    reference = audit.Reference(ref_built, ref_state, "runs/ref", "feedback")
    result = audit.audit_run(algorithm, state, "CartPole", BOX, reference=reference, **SMALL)
    assert result.reference == audit.ReferenceRun("runs/ref", "feedback", 3)
    keys, mine_at, theirs_at = audit.audit_keys(0), by_hand(algorithm), by_hand(ref_built)
    fresh_keys = jax.random.split(keys.fresh, SMALL["fresh_episodes"])
    search_keys = jax.random.split(keys.search, SMALL["search_episodes"])
    rows = audit.rows("agent", "feedback", result)  # audit.csv's, one per seed in order
    assert len(rows) == len(result.seeds) == 2
    for s, (seed_audit, row) in enumerate(zip(result.seeds, rows, strict=True)):
        found = [[seed_audit.worst["length"]], [seed_audit.grid_worst["length"]]]
        mine = mine_at(state[s], found, fresh_keys)
        theirs = np.mean([theirs_at(g, found, fresh_keys) for g in ref_state], axis=0)
        r = seed_audit.regret
        assert seed_audit.fresh_return == pytest.approx(mine[0].mean(), abs=1e-4)
        assert r.reference_fresh_return == pytest.approx(theirs[0].mean(), abs=1e-4)
        assert r.fresh_regret == pytest.approx(theirs[0].mean() - mine[0].mean(), abs=1e-4)
        ci = stats.bootstrap_ci(theirs[0] - mine[0], np.mean, seed=0)
        np.testing.assert_allclose(r.fresh_regret_ci, ci, atol=1e-4)
        assert r.grid_fresh_regret == pytest.approx(theirs[1].mean() - mine[1].mean(), abs=1e-4)
        # Every model the search scored, scored by the seed's return minus the reference's
        # mean over its 3 seeds, on the search's episodes: minus the regret.
        searched = seed_audit.searched
        minus = mine_at(state[s], searched, search_keys) - np.mean(
            [theirs_at(g, searched, search_keys) for g in ref_state], axis=0
        )
        np.testing.assert_allclose(seed_audit.searched_returns, minus.mean(axis=1), atol=1e-4)
        # the seed's row reports the same, recomputed by hand above
        assert row["seed"] == s and row["worst_length"] == found[0][0]
        assert row["grid_worst_length"] == found[1][0]
        expected = {
            "fresh_return": mine[0].mean(),
            "reference_fresh_return": theirs[0].mean(),
            "fresh_regret": theirs[0].mean() - mine[0].mean(),
            "fresh_regret_ci_low": ci[0],
            "fresh_regret_ci_high": ci[1],
            "grid_fresh_return": mine[1].mean(),
            "grid_reference_fresh_return": theirs[1].mean(),
            "grid_fresh_regret": theirs[1].mean() - mine[1].mean(),
        }
        assert {k: row[k] for k in expected} == pytest.approx(expected, abs=1e-4)
        # its search score, reported as a regret: the reference's mean return minus the seed's
        (at,) = np.flatnonzero(np.asarray(searched)[:, 0] == found[0][0])
        assert row["search_regret"] == pytest.approx(-minus[at].mean(), abs=1e-4)
        reference = (row["reference_run"], row["reference_algo"], row["reference_seeds"])
        assert reference == ("runs/ref", "feedback", 3)


def test_against_the_run_itself_every_regret_is_zero():
    algorithm, state = feedback_run([[0.3, 0.2, 0.0]])  # one seed: the reference's mean is it
    reference = audit.Reference(algorithm, state, "runs/self", "feedback")
    (seed_audit,) = audit.audit_run(algorithm, state, "CartPole", BOX, reference=reference,
                                    **SMALL).seeds  # fmt: skip
    assert (seed_audit.searched_returns == 0).all() and (seed_audit.progress[:, 1] == 0).all()
    assert seed_audit.search_return == seed_audit.validation_return == 0
    r = seed_audit.regret
    assert r.reference_fresh_return == pytest.approx(seed_audit.fresh_return, abs=1e-6)
    assert r.fresh_regret == r.grid_fresh_regret == 0
    assert r.fresh_regret_ci == r.grid_fresh_regret_ci == (0.0, 0.0)


LOWEST = np.array([1.9, 3.0])  # per agent seed, the model of its lowest return
PEAK = 4.2  # the reference's best model: where every seed's regret is largest


def noise(keys):
    """``(episodes,)``: an offset per episode key, the same for every run and model."""
    return (np.asarray(jax.random.key_data(keys))[:, -1] % 7).astype(np.float64) - 3.0


def bowl(values):
    """``(seeds, models)``: per agent seed, its mean return over the length, a bowl with
    its minimum 100 at ``LOWEST[seed]``."""
    v = np.asarray(values, np.float64)[..., 0]
    return 100.0 + 40.0 * ((v - LOWEST[:, None]) / 4.5) ** 2


def peak(values):
    """The reference's mean return: 120, but within 0.8 m of ``PEAK`` rising to 200 (a
    function of the model alone, as a run's return is)."""
    v = np.asarray(values, np.float64)[..., 0]
    return 120.0 + 80.0 * np.maximum(0.0, 1.0 - np.abs(v - PEAK) / 0.8)


def test_the_model_found_is_the_largest_regret_not_the_lowest_return(monkeypatch):
    # Closed-form returns with common episode noise: each agent seed does worst at
    # LOWEST[seed], but its regret is largest at PEAK, where the reference does best.
    agent = lambda state, values, keys: bowl(values)[..., None] + noise(keys)
    theirs = lambda state, values, keys: peak(values)[..., None] + noise(keys)
    monkeypatch.setattr(protocol, "returns_fn", lambda *args: agent)
    monkeypatch.setattr(protocol, "reference_returns_fn", lambda *args: theirs)
    algorithm, state = feedback_run(AGENT)
    reference = audit.Reference(algorithm, jnp.zeros(3), "runs/peak", "fake")  # 3 seeds
    settings = dict(SMALL, budget=64)
    by_regret = audit.audit_run(algorithm, state, "CartPole", BOX, reference=reference, **settings)
    by_return = audit.audit_run(algorithm, state, "CartPole", BOX, **settings)
    on_fresh = noise(jax.random.split(audit.audit_keys(0).fresh, SMALL["fresh_episodes"])).mean()
    for s, (regret, lowest) in enumerate(zip(by_regret.seeds, by_return.seeds, strict=True)):
        assert abs(lowest.worst["length"] - LOWEST[s]) < 0.15  # the return audit's pick
        assert abs(regret.worst["length"] - PEAK) < 0.1, regret.worst  # the regret audit's
        # Of every model the search scored, the one reported has the largest regret (the
        # lowest score, seed minus reference): the episodes' noise cancels in the difference.
        assert regret.search_return == regret.searched_returns.min() == regret.progress[-1, 1]
        at = np.full((2, 1, 1), regret.worst["length"])
        want = float(peak(at)[s, 0] - bowl(at)[s, 0])
        assert regret.validation_return == pytest.approx(-want, abs=1e-9)
        assert regret.regret.fresh_regret == pytest.approx(want, abs=1e-9)
        assert regret.fresh_return == pytest.approx(bowl(at)[s, 0] + on_fresh, abs=1e-9)
    assert by_return.reference is None and by_return.seeds[0].regret is None


def test_an_audit_by_regret_refuses_halving_and_a_reference_without_the_task():
    algorithm, state = feedback_run(AGENT)
    reference = audit.Reference(algorithm, state, "runs/ref", "feedback")
    with pytest.raises(ValueError, match="scores every model on every episode; got tie_mass=0.9"):
        audit.audit_run(algorithm, state, "CartPole", BOX, reference=reference, tie_mass=0.9)
    acrobot, acrobot_state = feedback_run(AGENT, task="Acrobot")
    other = audit.Reference(acrobot, acrobot_state, "runs/acro", "feedback")
    with pytest.raises(ValueError, match=r"reference run runs/acro learned \['Acrobot'\], not"):
        audit.audit_run(algorithm, state, "CartPole", BOX, reference=other)


@pytest.fixture(scope="module")
def one_seed_run(tmp_path_factory):
    """A tiny ASAP run of one seed: as its own reference, its regret is 0 everywhere."""
    out = tmp_path_factory.mktemp("runs") / "asap"
    flags = "--algo asap --seeds 1 --max-steps 2000 --chunk-steps 2000 --eval-episodes 0"
    assert train.main([*flags.split(), "--out", str(out)]) == 0
    return out


ATTACK = ["--attack", "CartPole:length=0.5~5,masspole=0.05~0.5", "--budget", "32",
          "--search-episodes", "2", "--validation-episodes", "3", "--final-episodes", "4",
          "--episodes", "5", "--lanes", "4"]  # fmt: skip


def markdown_rows(text):
    """Every row of the Markdown tables in ``text`` (rules left out), its cells stripped."""
    lines = [line.strip() for line in text.splitlines() if line.startswith("|")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    return [row for row in cells if not all(set(c) <= {"-"} for c in row)]


def test_attack_with_a_reference_run_writes_the_regret_and_names_the_reference(
    one_seed_run, tmp_path, capsys
):
    out, ref = tmp_path / "audit", str(one_seed_run)
    assert eval_sweep.main([ref, *ATTACK, "--reference-run", ref, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    with open(out / "audit.csv", newline="") as f:
        (row,) = csv.DictReader(f)
    named = (row["reference_run"], row["reference_algo"], row["reference_seeds"])
    assert named == (ref, "asap", "1")
    assert "search_return" not in row and "validation_return" not in row
    regrets = ["search_regret", "validation_regret", "fresh_regret", "fresh_regret_ci_low",
               "fresh_regret_ci_high", "grid_search_regret", "grid_fresh_regret"]  # fmt: skip
    assert {float(row[name]) for name in regrets} == {0.0}
    assert float(row["reference_fresh_return"]) == pytest.approx(float(row["fresh_return"]))
    # The table, in audit.md and printed last: the seed's fresh return, the reference's,
    # the regret and its interval, as the CSV has them.
    one = lambda name: f"{float(row[name]):.1f}"
    want = [
        ["seed", "length [m]", "masspole [kg]", "fresh return", "reference's", "regret",
         "95% interval", "grid's regret", "its interval"],
        ["0", f"{float(row['worst_length']):.4g}", f"{float(row['worst_masspole']):.4g}",
         one("fresh_return"), one("reference_fresh_return"), one("fresh_regret"),
         "0.0 to 0.0", one("grid_fresh_regret"), "0.0 to 0.0"],
    ]  # fmt: skip
    summary = (out / "audit.md").read_text()
    assert markdown_rows(summary) == want
    assert f"by regret against the reference run {ref} (asap, 1 seed)" in summary
    assert markdown_rows(printed[printed.index("the model found per seed (by regret") :]) == want
    saved = json.loads((out / "audit.json").read_text())["audits"][0]
    assert saved["reference"] == {"run": ref, "algo": "asap", "seeds": 1}
    assert {p[1] for p in saved["seeds"][0]["progress"]} == {0.0}
    assert (out / "audit_CartPole.png").stat().st_size > 0
    assert (out / "audit_CartPole_models.png").stat().st_size > 0


def test_a_reference_without_the_attacked_task_or_with_halving_is_refused(
    one_seed_run, tmp_path, capsys, monkeypatch
):
    out, run = tmp_path / "never", str(one_seed_run)
    with pytest.raises(SystemExit) as exit_:
        eval_sweep.main([run, *ATTACK, "--reference-run", run, "--halve", "--out", str(out)])
    assert exit_.value.code == 2 and "--halve ties returns" in capsys.readouterr().err
    # A reference that learned Acrobot only, restored as a fake run (a real one trains ~20 s).
    restore, acrobot = algorithms.restore, feedback_run(AGENT, task="Acrobot")
    fake = lambda path: (*acrobot, {"algo": "dqn"}) if path == "runs/acrobot" else restore(path)
    monkeypatch.setattr(algorithms, "restore", fake)
    argv = [run, *ATTACK, "--reference-run", "runs/acrobot", "--out", str(out)]
    assert eval_sweep.main(argv) == 2
    assert "--reference-run runs/acrobot learned ['Acrobot'], not ['CartPole']" in (
        capsys.readouterr().err
    )
    assert not out.exists()
