"""Figure 1 from a results file (``plot skill-usage``), and its one-line refusals."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from tests.plots.figure_checks import FigureRecorder, check_png, check_vector
from tests.plots.study_files import (
    CONFIRM_STEP,
    RULE1_STEPS,
    TRACE_STEPS,
    write_results,
    write_traced_results,
)
from ucmesl_cli.cli.main import main
from ucmesl_cli.plots import skill_usage
from ucmesl_cli.storage.results_file import load_results


@pytest.fixture(scope="module")
def traced(tmp_path_factory):
    return write_traced_results(tmp_path_factory.mktemp("traced") / "results.h5")


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


def test_figure_of_a_stored_rule_episode(traced, tmp_path, capsys, monkeypatch):
    rec = FigureRecorder(monkeypatch, skill_usage)
    out = tmp_path / "fig1.png"
    assert main(["plot", "skill-usage", str(traced), "--method", "rule", "--episode", "1",
                 "--window", "2", "-o", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    check_png(out, min_width=2000, min_height=1500)
    fig = rec.figures[0]
    top, mid, bot, rules = fig.axes[:4]
    # the stacked areas: frontier exploration, then the safety region during Rule 1, then
    # confirmation / approach
    assert len(top.collections) == 4
    labels = [t.get_text() for t in top.get_legend().get_texts()]
    assert labels[0].startswith("frontier exploration") and labels[3].startswith("safety")
    assert [ln.get_label() for ln in mid.lines][:2] == [r"$v_t^{max}$", r"$\bar H_{global}$"]
    # h_crit from the file's config, and the Rule 1 steps counted in the legend
    assert any(np.allclose(ln.get_ydata(), 0.75) for ln in bot.lines)
    a, b = RULE1_STEPS
    assert f"Rule 1 override ({b - a} steps)" in [t.get_text()
                                                  for t in bot.get_legend().get_texts()]
    # the confirmation of episode 1 at step CONFIRM_STEP + 1 (t = (step + 1) * 0.1 s)
    when = (CONFIRM_STEP + 1 + 1) * 0.1
    assert any(np.allclose(ln.get_xdata(), when, atol=1e-4) for ln in mid.lines)
    # the rule panel: rules 5, 1, 3 in turn
    step = rules.lines[0].get_ydata()
    assert sorted(set(np.asarray(step, dtype=int).tolist())) == [1, 3, 5]
    assert "1 safety override" in [t.get_text() for t in rules.get_yticklabels()]
    title = fig._suptitle.get_text()
    assert "rubble" in title and "rule" in title and "episode 1" in title
    assert "3 switches" in title and "1 confirmation" in title


def test_vector_output(traced, tmp_path):
    out = tmp_path / "fig1.svg"
    assert main(["plot", "skill-usage", str(traced), "--method", "rule", "-o", str(out)]) == 0
    check_vector(out)


def test_the_stored_trace_in_the_drawing_layout(traced):
    data = load_results(traced)
    trace, confirmations, _ = skill_usage.results_episode(data, traced, method="rule",
                                                          episode=0)
    assert trace["descriptor"].shape == (TRACE_STEPS, 1, 3)
    assert trace["t"][0, 0] == pytest.approx(0.1)
    assert confirmations == [pytest.approx((CONFIRM_STEP + 1) * 0.1)]
    region = skill_usage.behaviour_regions(trace["descriptor"][:, 0], trace["hazard"][:, 0],
                                           0.75)
    a, b = RULE1_STEPS
    assert set(region[:a]) == {0} and set(region[a:b]) == {3} and set(region[130:]) == {1}
    assert trace["fired_rule"][a, 0] == 1


@pytest.mark.parametrize(("argv", "needles"), [
    (["--method", "learned"], ("holds no method 'learned'", "rule, frontier-pid")),
    (["--method", "frontier-pid"], ("does not switch skills",)),
    (["--method", "rule", "--episode", "2"], ("--episode 2 is out of range", "0..1")),
    (["--method", "rule", "--episode", "-1"], ("out of range",)),
    (["--method", "rule", "--family", "flood"], ("family 'flood'", "rubble")),
    (["--method", "rule", "--family", "moon"], ("unknown family 'moon'",)),
    (["--method", "rule", "--degradation", "high"], ("degradation 'high'", "low")),
    (["--method", "rule", "--window", "0"], ("--window must be > 0",)),
])
def test_bad_requests_are_one_line_errors(traced, tmp_path, capsys, argv, needles):
    out = tmp_path / "f.png"
    assert main(["plot", "skill-usage", str(traced), *argv, "-o", str(out)]) == 1
    _one_line_error(capsys, *needles)
    assert not out.exists()


def test_files_without_usable_traces(tmp_path, capsys):
    plain = write_results(tmp_path / "plain.h5", families=("rubble",), levels=("low",), n=2)
    assert main(["plot", "skill-usage", str(plain), "--method", "rule",
                 "-o", str(tmp_path / "f.png")]) == 1
    _one_line_error(capsys, "holds no per-step traces", "evaluate --trace")
    assert main(["plot", "skill-usage", str(tmp_path / "absent.h5"),
                 "-o", str(tmp_path / "f.png")]) == 1
    _one_line_error(capsys, "no such file")


def test_a_version_2_file_is_read_and_refused_for_the_figure(tmp_path, capsys):
    """Files of results format 2 have traces without the running skill: they still load
    (tables, plots of the rows), and the figure says what is missing in one line."""
    old = write_traced_results(tmp_path / "old.h5")
    with h5py.File(old, "a") as h5:
        h5.attrs["format_version"] = 2
        for key in ("elite", "cell", "descriptor", "region", "rule", "rule1", "queried",
                    "switched", "confirmed", "t"):
            del h5["traces"][key]
        h5["traces"].attrs["keys"] = '["g", "true_pose"]'
    data = load_results(old)
    assert data.header["format_version"] == 2 and set(data.traces[0]) == {"g", "true_pose"}
    assert main(["plot", "skill-usage", str(old), "--method", "rule",
                 "-o", str(tmp_path / "f.png")]) == 1
    _one_line_error(capsys, "results format version 2", "lack the running skill")


def test_a_newer_version_is_refused_in_one_line(tmp_path, capsys):
    new = write_traced_results(tmp_path / "new.h5")
    with h5py.File(new, "a") as h5:
        h5.attrs["format_version"] = 99
    assert main(["plot", "skill-usage", str(new), "--method", "rule",
                 "-o", str(tmp_path / "f.png")]) == 1
    _one_line_error(capsys, "99")


def test_a_window_longer_than_the_episode():
    region = np.array([0, 0, 1, 3])
    shares = skill_usage.region_shares(region, 200)
    assert shares.shape == (4, 4) and np.allclose(shares.sum(axis=0), 1)
