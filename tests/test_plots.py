"""The figures do not mislead: fixed value ranges, units, solved marks, legible curves."""

from __future__ import annotations

import csv

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import QuadMesh

from robust_options import envs, plots, sweep, sweep_report
from robust_options.algorithm import METRICS

CARTPOLE, ACROBOT = envs.TASKS["CartPole"], envs.TASKS["Acrobot"]
LENGTHS, MASSES = np.linspace(0.5, 5.0, 19), np.array([0.05, 0.2, 0.35, 0.5])


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def mesh_of(fig):
    (mesh,) = [c for c in fig.axes[0].collections if isinstance(c, QuadMesh)]
    return mesh


def heatmap(values, spec=CARTPOLE, steps=200, **kw):
    return plots.sweep_heatmap_figure(
        LENGTHS, MASSES, values, ("length", "masspole"), "t", spec.return_range(steps), **kw
    )


def test_a_near_constant_grid_is_one_colour_on_the_tasks_return_range():
    values = np.full((19, 4), 200.0)
    values[3, 1] = 199.98  # autoscaled, this cell was the darkest of the map
    fig = heatmap(values, solved=CARTPOLE.solved)
    fig.canvas.draw()
    mesh = mesh_of(fig)
    assert mesh.get_clim() == CARTPOLE.return_range(200) == (0.0, 200.0)
    colours = mesh.to_rgba(mesh.get_array())
    assert np.abs(colours - colours[0]).max() < 2 / 255  # one colour, to the eye and the byte
    bar_ax = fig.axes[1]
    assert bar_ax.yaxis.get_offset_text().get_text() == ""
    assert "every cell solved" in fig.axes[0].get_title()
    assert "199.98 to 200" in fig.axes[0].get_title()


def test_a_negative_return_task_spans_minus_t_to_zero():
    fig = heatmap(np.full((19, 4), -80.0), spec=ACROBOT, steps=500)
    assert mesh_of(fig).get_clim() == (-500.0, 0.0)


def test_cells_below_solved_are_crossed_and_the_threshold_is_on_the_colorbar():
    values = np.full((19, 4), 200.0)
    values[0, 2], values[18, 3] = 194.9, 12.0
    fig = heatmap(values, solved=195.0)
    (crosses,) = fig.axes[0].collections[1:]
    got = {tuple(p) for p in np.round(crosses.get_offsets(), 6)}
    assert got == {(MASSES[2], LENGTHS[0]), (MASSES[3], LENGTHS[18])}  # (x = masspole, y)
    assert [tuple(line.get_ydata()) for line in fig.axes[1].lines] == [(195.0, 195.0)]
    assert "2 of 76" in fig.axes[0].get_title()
    assert "solved, 195" in fig.axes[1].get_ylabel()


def test_unsorted_axes_are_drawn_sorted_with_their_values():
    values = np.arange(19 * 4, dtype=float).reshape(19, 4)
    order = np.random.default_rng(0).permutation(19)
    fig = plots.sweep_heatmap_figure(
        LENGTHS[order], MASSES, values[order], ("a", "b"), "t", (0.0, 200.0)
    )
    np.testing.assert_array_equal(mesh_of(fig).get_array().reshape(19, 4), values)


def test_data_outside_the_range_widens_the_limits_instead_of_being_clipped():
    values = np.full((19, 4), 100.0)
    values[0, 0] = 250.0
    assert mesh_of(heatmap(values)).get_clim() == (0.0, 250.0)


def test_bad_heatmap_inputs_are_refused_by_name():
    with pytest.raises(ValueError, match=r"shape \(4, 19\)"):
        heatmap(np.zeros((4, 19)))
    with pytest.raises(ValueError, match="low < high"):
        plots.sweep_heatmap_figure(LENGTHS, MASSES, np.zeros((19, 4)), ("a", "b"), "t", (1, 1))


def test_axis_labels_carry_units_and_say_length_is_the_half_length():
    length = plots.axis_label(CARTPOLE, "length")
    assert length.startswith(CARTPOLE.axis_label) and "half the pole's length" in length
    assert plots.axis_label(CARTPOLE, "masspole") == "masspole [kg]: mass of the pole"
    assert plots.axis_label(ACROBOT, "link_mass_2").startswith("link_mass_2 [kg]")
    assert plots.axis_label(ACROBOT, "link_moi").startswith("link_moi [kg m^2]")
    with pytest.raises(ValueError, match="'lenght'"):
        plots.axis_label(CARTPOLE, "lenght")


def test_sweep_curves_span_the_return_range_with_units_and_the_episode_count():
    returns = np.array([[200.0, 199.99, 200.0], [200.0, 200.0, 199.98]])
    label = plots.axis_label(CARTPOLE, "length")
    fig = plots.sweep_curves_figure(
        {"asap": (np.array([0.5, 2.0, 5.0]), returns)}, label, "CartPole", (0.0, 200.0),
        ylabel="mean return over 100 episodes", solved=195.0,
    )  # fmt: skip
    fig.canvas.draw()
    ax = fig.axes[0]
    low, high = ax.get_ylim()
    assert low < 0.0 and 200.0 < high < 210.0
    assert ax.get_xlabel() == label and "[m]" in label
    assert ax.get_ylabel() == "mean return over 100 episodes"
    assert ax.yaxis.get_offset_text().get_text() == ""


def write_metrics(path, nonfinite_at=None):
    """3 chunks x 2 seeds of a deep-like run on two tasks; ``nonfinite_loss`` fires once."""
    rows = []
    for chunk in (1, 2, 3):
        for seed in (0, 1):
            fired = (chunk, seed) == nonfinite_at
            rows.append({
                "chunk": chunk, "seed": seed, "done": float(chunk == 3),
                "env_steps/CartPole": 100.0 * chunk, "env_steps/Acrobot": 100.0 * chunk,
                "episode_return/CartPole": "" if chunk == 1 else 10.0 * chunk + seed,
                "loss": 1.0 / chunk, "nonfinite_loss": float(fired),
                "first_nonfinite_step": 150.0 if fired else -1.0,
            })  # fmt: skip
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def panels(fig):
    return [ax for ax in fig.axes if ax.axison and ax.get_title()]


def test_curves_drop_failure_counters_that_never_fired(tmp_path):
    fig = plots.learning_curves_figure(write_metrics(tmp_path / "m.csv"), "rodqn")
    titles = [ax.get_title() for ax in panels(fig)]
    # Each panel says what its metric counts, the one meaning of its name in every family.
    assert titles == [f"{METRICS['episode_return']}, CartPole", METRICS["loss"]]
    assert titles[0] == "mean return of the last return_window episodes, CartPole"
    suptitle = fig.get_suptitle()
    assert suptitle.startswith("rodqn: learning curves, 2 seeds")
    assert "mean over seeds" in suptitle and "min-max over seeds" in suptitle
    # Per task, as --max-steps counts: a per-task metric against its own task's env steps.
    assert [ax.get_xlabel() for ax in panels(fig)] == ["env steps of CartPole",
                                                       "env steps per task"]  # fmt: skip
    for ax in panels(fig):
        np.testing.assert_array_equal(ax.lines[0].get_xdata(), [100.0, 200.0, 300.0])
    mean = panels(fig)[0].lines[0].get_ydata()
    np.testing.assert_array_equal(mean[1:], [20.5, 30.5])  # the mean over seeds; NaN first


def test_curves_of_tasks_that_stepped_apart_say_the_mean_and_one_task_all_environments(
    tmp_path,
):
    rows = write_metrics(tmp_path / "m.csv")
    for r in rows:  # Acrobot's share of an alternating schedule: half of CartPole's steps
        r["env_steps/Acrobot"] = str(float(r["env_steps/Acrobot"]) / 2)
    ax = panels(plots.learning_curves_figure(rows, "odqn"))[1]
    assert ax.get_xlabel() == "env steps per task (mean over 2 tasks)"
    np.testing.assert_array_equal(ax.lines[0].get_xdata(), [75.0, 150.0, 225.0])
    one = [{"chunk": "1", "seed": "0", "env_steps": "600", "chunk_episodes": "12"}]
    (ax,) = panels(plots.learning_curves_figure(one, "asap"))
    assert ax.get_title() == METRICS["chunk_episodes"] == "episodes finished in the chunk"
    assert ax.get_xlabel() == "env steps (all environments)"


def test_a_counter_that_fired_is_drawn_in_red(tmp_path):
    rows = write_metrics(tmp_path / "m.csv", nonfinite_at=(2, 1))
    fig = plots.learning_curves_figure(rows, "rodqn")
    failing = [ax for ax in panels(fig) if ax.title.get_color() == "tab:red"]
    assert [ax.get_title() for ax in failing] == [
        METRICS["nonfinite_loss"], METRICS["first_nonfinite_step"]
    ]  # fmt: skip
    assert len(panels(fig)) == 4
    assert np.asarray(failing[0].lines[0].get_ydata())[1] == 0.5  # one of two seeds fired


def test_curves_are_a_grid_of_at_most_three_columns(tmp_path):
    rows = [{"chunk": "1", "seed": "0", "env_steps": "10", **{f"m{i}": "1" for i in range(7)}}]
    fig = plots.learning_curves_figure(rows, "asap")
    grid = {(ax.get_subplotspec().rowspan.start, ax.get_subplotspec().colspan.start)
            for ax in panels(fig)}  # fmt: skip
    assert len(grid) == 7 and max(c for _, c in grid) == 2 and max(r for r, _ in grid) == 2
    write_metrics(tmp_path / "m.csv")
    plots.learning_curves(tmp_path / "m.csv", tmp_path / "c.png", "asap")
    assert (tmp_path / "c.png").stat().st_size > 0
    with pytest.raises(ValueError, match="no rows"):
        plots.learning_curves_figure([], "asap")


def a_sweep(task, axes, value):
    shape = tuple(len(v) for v in axes.values())
    mesh = np.meshgrid(*axes.values(), indexing="ij")
    settings = {k: m.ravel() for k, m in zip(axes, mesh, strict=True)}
    returns = np.full((2, int(np.prod(shape)), 3), value)
    return sweep.TaskSweep(task, axes, settings, returns, returns[:, 0])


def test_eval_sweep_draws_each_task_on_its_runs_return_range(tmp_path, monkeypatch):
    got = {}
    monkeypatch.setattr(plots, "sweep_heatmap", lambda *a, **kw: got.update(heat=(a, kw)))
    monkeypatch.setattr(plots, "sweep_curves", lambda *a, **kw: got.update(line=(a, kw)))
    sweeps = {
        "asap": [
            a_sweep("CartPole", {"length": LENGTHS, "masspole": MASSES}, 300.0),
            a_sweep("Acrobot", {"link_mass_1": np.array([1.0, 2.0])}, -90.0),
        ]
    }
    sweep_report.figures(str(tmp_path), sweeps, None, {"asap": {"CartPole": 300, "Acrobot": 400}})
    args, kw = got["heat"]
    assert args[3] == (plots.axis_label(CARTPOLE, "length"), "masspole [kg]: mass of the pole")
    assert args[6] == (0.0, 300.0) and kw["solved"] == CARTPOLE.solved
    assert kw["colorbar_label"] == "mean return over 3 episodes, 2 seeds"
    args, kw = got["line"]
    assert args[1] == ACROBOT.axis_label + ": mass of link 1" and args[4] == (-400.0, 0.0)
    assert kw["ylabel"] == "mean return over 3 episodes"
    longer = a_sweep("CartPole", {"max_steps_in_episode": np.array([100.0, 500.0])}, 0.0)
    assert sweep_report.return_range(longer, 200) == (0.0, 500.0)


def test_ropis_non_converged_rpvi_counter_is_a_failure_signal():
    rows = [{"chunk": str(c), "seed": "0", "env_steps": str(c), "rpvi_failures": str(float(c == 2))}
            for c in (1, 2)]  # fmt: skip
    (panel,) = panels(plots.learning_curves_figure(rows, "ropi"))
    assert panel.title.get_color() == "tab:red"
    quiet = [{**r, "rpvi_failures": "0.0", "value": "1.0"} for r in rows]
    assert [ax.get_title() for ax in panels(plots.learning_curves_figure(quiet, "ropi"))] == [
        METRICS["value"]
    ]
