"""``plot archive`` and ``plot growth``: clipped colour scale, Greek axes, formats, offset QD."""

from __future__ import annotations

import numpy as np
import pytest

from tests.plots.figure_checks import (
    FigureRecorder,
    axes_with_data,
    check_png,
    check_vector,
)
from tests.plots.study_files import write_grown_archive
from ucmesl_cli.cli.main import main
from ucmesl_cli.experiments import statistics as st
from ucmesl_cli.plots import archive as archive_plot
from ucmesl_cli.storage.archive_file import load_archive


@pytest.fixture(scope="module")
def archives(tmp_path_factory):
    d = tmp_path_factory.mktemp("archives")
    return [write_grown_archive(d / f"run{i}.h5", seed=i) for i in range(2)]


def test_colour_limits_clip_an_outlier():
    q = np.r_[np.linspace(1.0, 2.0, 99), -20.0]
    lo, hi, extend = archive_plot.colour_limits(q)
    assert lo > 0.9 and hi <= 2.0  # the outlier does not set the scale
    assert extend in ("min", "both")
    assert archive_plot.colour_limits(np.array([3.0]))[:2] == (2.5, 3.5)
    assert archive_plot.colour_limits(np.array([]))[2] == "neither"


def test_archive_png_is_high_resolution_with_greek_axes_and_marked_clip(archives, tmp_path,
                                                                         monkeypatch):
    rec = FigureRecorder(monkeypatch, archive_plot)
    data = load_archive(archives[0])
    arrays = data.as_arrays()
    arrays["quality"][0] = -20.0  # one outlier elite
    out = archive_plot.render_archive(data, tmp_path / "a.png")
    check_png(out, min_width=3000, dpi=200)
    fig = rec.figures[0]
    labels = [ax.get_xlabel() for ax in fig.axes] + [ax.get_ylabel() for ax in fig.axes]
    assert any(r"$\rho$" in t for t in labels) and any(r"$\kappa$" in t for t in labels)
    assert not any("normalised)" in t for t in labels)
    colourbar = [ax for ax in fig.axes if "clipped to p2-p98" in ax.get_ylabel()]
    assert len(colourbar) == 1
    assert len(axes_with_data(fig)) >= 4  # three heat maps and the growth panel


@pytest.mark.parametrize("suffix", [".pdf", ".svg"])
def test_archive_vector_formats(archives, tmp_path, capsys, suffix):
    out = tmp_path / f"a{suffix}"
    assert main(["plot", "archive", str(archives[0]), "-o", str(out)]) == 0
    check_vector(out)


def test_offset_qd_score_only_grows_while_the_plain_sum_falls(archives):
    data = load_archive(archives[0])
    h = data.history
    cells = int(np.prod(data.grid))
    assert np.any(np.diff(h["qd_score"]) < 0)  # the fixture's plain sum falls
    offset = archive_plot.archive_offset(data)
    assert offset <= min(0.0, float(data.as_arrays()["quality"].min()))
    series = archive_plot.growth_series(data, offset)["qd_offset"]
    assert np.all(np.diff(series) >= -1e-9)
    filled = np.rint(h["coverage"] * cells)
    assert series == pytest.approx(h["qd_score"] - offset * filled)


def test_qd_offset_rules():
    assert st.qd_offset([1.0, 2.0]) == 0.0
    assert st.qd_offset([-1.5, 2.0]) == -2.0
    # a history step that filled 2 cells with QD +(-6): mean new Q -3, below every elite
    h = {"qd_score": np.array([0.0, -6.0]), "coverage": np.array([0.0, 0.25])}
    assert st.qd_offset([-1.0], h, cells=8) == -3.0
    assert float(st.offset_qd_score(-6.0, 2, -3.0)) == 0.0


def test_inspect_archive_reports_both_qd_scores(archives, capsys):
    assert main(["inspect-archive", str(archives[0]), "--json"]) == 0
    import json
    r = json.loads(capsys.readouterr().out)
    assert r["qd_offset"] <= 0
    assert r["qd_score_offset"] == pytest.approx(r["qd_score"] - r["qd_offset"] * r["filled"])
    assert main(["inspect-archive", str(archives[0])]) == 0
    text = capsys.readouterr().out
    assert "QD-score (plain sum)" in text and "QD-score (offset" in text


def test_growth_overlays_runs_with_a_band(archives, tmp_path, monkeypatch, capsys):
    rec = FigureRecorder(monkeypatch, archive_plot)
    out = tmp_path / "g.png"
    assert main(["plot", "growth", *map(str, archives), "-o", str(out)]) == 0
    check_png(out, min_width=2000)
    fig = rec.figures[0]
    cov = fig.axes[0]
    assert len(cov.lines) == 3  # two runs and their mean
    assert cov.collections  # the ± std band
    assert "offset" in fig.axes[1].get_ylabel()


def test_bad_outputs_are_refused(archives, tmp_path, capsys):
    assert main(["plot", "archive", str(archives[0]), "-o", str(tmp_path / "a.gif")]) == 1
    assert "must end in one of .png, .pdf, .svg" in capsys.readouterr().err
    assert main(["plot", "archive", str(archives[0]), "-o", str(tmp_path / "a.png"),
                 "--dpi", "10"]) == 1
    assert "--dpi" in capsys.readouterr().err
