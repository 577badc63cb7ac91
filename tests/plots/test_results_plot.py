"""``plot results``, ``plot ablation`` and ``plot training`` on hand-made study files."""

from __future__ import annotations

import numpy as np
import pytest

from tests.plots.figure_checks import FigureRecorder, axes_with_data, check_png, check_vector
from tests.plots.study_files import VICTIMS, write_ablation, write_results
from ucmesl_cli.cli.main import main
from ucmesl_cli.config import load_config
from ucmesl_cli.plots import results as results_plot
from ucmesl_cli.storage.policy_file import PolicyData, load_policy_file, save_policy
from ucmesl_cli.storage.results_file import load_results


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    return {"results": write_results(d / "results.h5"),
            "low": write_results(d / "low.h5", levels=("low",), families=("rubble",)),
            "ablation": write_ablation(d / "ablate.h5")}


def test_results_panels_per_metric_and_family_with_bands(files, tmp_path, monkeypatch,
                                                         capsys):
    rec = FigureRecorder(monkeypatch, results_plot)
    out = tmp_path / "r.png"
    assert main(["plot", "results", str(files["results"]), "-o", str(out)]) == 0
    check_png(out, min_width=1500, min_height=1500, dpi=200)
    fig = rec.figures[0]
    panels = axes_with_data(fig)
    assert len(panels) == 3 * 2  # victims, TTFV, coverage x rubble, flood
    first = panels[0]
    assert len(first.lines) == len(VICTIMS) and len(first.collections) == len(VICTIMS)
    assert [t.get_text() for t in first.get_xticklabels()] == ["none", "low", "medium", "high"]
    assert {ax.get_title() for ax in panels} >= {"Rubble", "Flood"}
    # the plotted mean is the rows' mean
    data = load_results(files["results"])
    r = data.rows
    m = (r["method"] == "learned") & (r["family"] == "rubble") & (r["degradation"] == "none")
    assert first.lines[0].get_ydata()[0] == pytest.approx(r["victims"][m].mean())


def test_results_one_level_uses_whiskers_and_vector_output(files, tmp_path, capsys):
    out = tmp_path / "r.svg"
    assert main(["plot", "results", str(files["low"]), "-o", str(out),
                 "--metrics", "victims,hazard"]) == 0
    check_vector(out)
    assert main(["plot", "results", str(files["low"]), "-o", str(tmp_path / "x.png"),
                 "--metrics", "luck"]) == 1
    assert "unknown --metrics luck" in capsys.readouterr().err


def test_ablation_bars_with_paper_ticks(files, tmp_path, monkeypatch, capsys):
    rec = FigureRecorder(monkeypatch, results_plot)
    out = tmp_path / "ab.png"
    assert main(["plot", "ablation", str(files["ablation"]), "-o", str(out)]) == 0
    check_png(out, min_width=2000)
    fig = rec.figures[0]
    panels = axes_with_data(fig)
    assert len(panels) == 4
    assert len(panels[0].patches) == 7  # one bar per Table 3 variant
    labels = [t.get_text() for t in panels[0].get_yticklabels()]
    assert labels[0] == "Full UC-MESL (learned)" and "Fixed skill (random)" in labels
    ticks = panels[0].collections[-1].get_offsets()
    assert float(ticks[0][0]) == pytest.approx(2.41)  # the paper's full UC-MESL victims
    # an evaluate results file is not an ablation file
    assert main(["plot", "ablation", str(files["results"]), "-o", str(tmp_path / "n.png")]) == 1


def _policy(path, algo, rows):
    """A policy file with a checkpoint history (its weights are not read here)."""
    space = {"low": np.zeros(2), "high": np.ones(2), "dtype": "float32", "shape": (2,)}
    data = PolicyData(algo=algo, config_json=load_config("smoke").to_json(),
                      weights={"w": np.zeros((2, 2))}, hyper={}, observation_space=space,
                      action_space=space)
    data.history = {"timesteps": np.arange(1, rows + 1) * 100.0,
                    "episodes": np.arange(1, rows + 1) * 2.0,
                    "mean_reward": np.linspace(-1, 1, rows),
                    "mean_victims": np.linspace(0, 2, rows),
                    "wall_time": np.arange(rows, dtype=float)}
    save_policy(path, data)
    return path


def test_training_draws_policy_histories(tmp_path, monkeypatch, capsys):
    rec = FigureRecorder(monkeypatch, results_plot)
    ppo = _policy(tmp_path / "ppo.h5", "ppo", 6)
    assert load_policy_file(ppo).history["mean_reward"].shape == (6,)
    out = tmp_path / "t.png"
    assert main(["plot", "training", str(ppo), "-o", str(out)]) == 0
    check_png(out, min_width=2000)
    fig = rec.figures[0]
    assert len(axes_with_data(fig)) == 2
    assert list(fig.axes[0].lines[0].get_xdata()) == [100, 200, 300, 400, 500, 600]
    assert fig.axes[0].lines[0].get_label() == "PPO (ppo.h5)"


def test_training_refuses_files_without_history(files, tmp_path, capsys):
    assert main(["plot", "training", str(files["results"]), "-o", str(tmp_path / "t.png")]) == 1
    assert "training history" in capsys.readouterr().err


def test_render_training_direct(tmp_path, monkeypatch):
    rec = FigureRecorder(monkeypatch, results_plot)
    h = {"steps": np.array([10.0, 20.0, 30.0]), "mean_reward": np.array([0.1, 0.3, 0.2]),
         "mean_victims": np.array([0.0, 1.0, 1.5])}
    out = results_plot.render_training([("selector", h), ("empty", {})], tmp_path / "t.png")
    check_png(out, min_width=2000)
    legend = [t.get_text() for t in rec.figures[0].axes[0].get_legend().get_texts()]
    assert legend == ["selector", "empty (no rows)"]


def test_selector_and_rl_histories_get_rows_of_their_own(tmp_path, monkeypatch):
    # A selector's reward is per decision (~1), PPO's per control step summed (~60): on one
    # axis the selector's curve would be a flat line at zero.
    rec = FigureRecorder(monkeypatch, results_plot)
    sel = {"steps": np.array([512.0, 1024.0]), "mean_reward": np.array([-0.5, 0.4]),
           "mean_victims": np.array([0.8, 1.0])}
    ppo = {"timesteps": np.array([2048.0, 4096.0, 6144.0]),
           "mean_reward": np.array([20.0, 55.0, 60.0]), "mean_victims": np.array([0, .1, .3])}
    out = results_plot.render_training([("selector", sel), ("PPO", ppo)], tmp_path / "t.png")
    check_png(out, min_width=2000)
    axes = rec.figures[0].axes
    assert len(axes) == 4
    assert [ln.get_label() for ln in axes[0].lines] == ["selector"]
    assert [ln.get_label() for ln in axes[2].lines] == ["PPO"]
    assert axes[0].get_xlabel() == "selector decisions"
    assert axes[2].get_xlabel() == "environment steps"
    assert max(axes[0].get_ylim()) < 5  # scaled to the selector's rewards, not PPO's
