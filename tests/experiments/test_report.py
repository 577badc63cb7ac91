"""``build_report`` on hand-made study files: tables, records, claims and both documents."""

from __future__ import annotations

import csv
import math

import pytest

from tests.plots.study_files import write_ablation, write_grown_archive, write_results
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments import paper_values as paper
from ucmesl_cli.experiments.claims import FAILS, HOLDS, NOT_TESTED
from ucmesl_cli.experiments.report import build_report, merge_results, read_study


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    files = [write_results(d / "results.h5"), write_ablation(d / "ablate.h5"),
             write_grown_archive(d / "skills.h5")]
    out = d / "report"
    return files, out, build_report(files, out)


def test_tables_and_documents_are_written(study):
    _, out, report = study
    names = {p.name for p in report.tables}
    for stem in ("table1-none", "table1-low", "table1-high", "table2", "table3", "sec75",
                 "switching"):
        assert f"{stem}.csv" in names and f"{stem}.tex" in names
    md = report.markdown.read_text()
    assert "## Claims of the paper" in md and "### Table 2" in md
    assert "paper 2.41 ± 0.41" in md  # Table 1, rubble, learned victims, beside ours
    assert report.figures == []  # no figure maker handed in
    tex = (out / "tables" / "table2.tex").read_text()
    assert r"\begin{tabular}" in tex and r"$\Delta$" in tex and r"\toprule" in tex


def test_csv_records_hold_numbers_and_the_paper_values(study):
    _, out, _ = study
    with (out / "tables" / "table1-low.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    learned = next(r for r in rows if r["method"] == "learned" and r["family"] == "rubble")
    assert float(learned["victims_paper_mean"]) == paper.TABLE1["rubble"]["learned"]["victims"][0]
    lo, mean, hi = (float(learned[k]) for k in ("victims_ci_low", "victims_mean",
                                                 "victims_ci_high"))
    assert lo <= mean <= hi
    with (out / "tables" / "table2.csv").open() as fh:
        t2 = list(csv.DictReader(fh))
    assert {"delta", "delta_ci_low", "difference", "difference_ci_high"} <= set(t2[0])
    high = next(r for r in t2 if r["method"] == "ppo" and r["degradation"] == "high"
                and r["family"] == "rubble")
    assert float(high["delta_paper_mean"]) == paper.TABLE2["high"]["ppo"][0]


def test_claims_have_verdicts_from_the_numbers(study):
    _, _, report = study
    by = {c.text: c for c in report.claims}
    assert {c.verdict for c in report.claims} <= {HOLDS, FAILS, NOT_TESTED}
    # the fixture's learned method has the highest mean victims of the generator
    rule = next(c for t, c in by.items() if t.startswith("the learned selector"))
    assert rule.verdict in (HOLDS, FAILS) and "victims" in rule.evidence
    # the fixture archive's plain QD-score falls (new cells with negative Q)
    qd = next(c for t, c in by.items() if t.startswith("the QD-score"))
    assert qd.verdict == FAILS
    random = next(c for t, c in by.items() if "randomly chosen" in t)
    assert random.verdict in (HOLDS, FAILS) and "fixed-random" in random.evidence


def test_claims_without_data_are_not_tested(tmp_path):
    archive = write_grown_archive(tmp_path / "skills.h5")
    report = build_report([archive], tmp_path / "r")
    verdicts = {c.source: c.verdict for c in report.claims if c.source != "Sec. 7.10"}
    assert set(verdicts.values()) == {NOT_TESTED}


def test_overlapping_results_files_are_refused(tmp_path):
    a = write_results(tmp_path / "a.h5", levels=("low",), families=("rubble",), n=3)
    b = write_results(tmp_path / "b.h5", levels=("low",), families=("rubble",), n=3)
    with pytest.raises(UcmeslError, match="repeats episodes"):
        merge_results(read_study([a, b]).results)
    c = write_results(tmp_path / "c.h5", levels=("high",), families=("rubble",), n=3)
    rows, t_max = merge_results(read_study([a, c]).results)
    assert len(rows["method"]) == 2 * 4 * 3 and math.isfinite(t_max)


def test_foreign_files_are_one_line_errors(tmp_path):
    (tmp_path / "x.h5").write_bytes(b"not hdf5")
    with pytest.raises(UcmeslError, match="not an HDF5 file"):
        read_study([tmp_path / "x.h5"])
    with pytest.raises(UcmeslError, match="no such file"):
        read_study([tmp_path / "missing.h5"])
