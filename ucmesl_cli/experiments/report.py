"""``ucmesl report``: the study's tables, figures and claims from its output files.

:func:`build_report` reads any mix of output files (evaluation results, an ablation file,
skill archives, PPO/SAC policy files), recomputes every statistic from their rows, and writes
into one folder:

* ``REPORT.md``: Tables 1-3, Sec. 7.5 and Sec. 7.9 with the paper's values beside ours and
  95% bootstrap intervals, and a verdict (holds / fails / not tested) per qualitative claim;
* ``report.html``: the same, self-contained (every figure embedded as base64 PNG);
* ``figures/*.png``: the plots of ``ucmesl plot``;
* ``tables/*.csv`` (numbers, one column per quantity) and ``tables/*.tex`` (booktabs).

The verdicts compare point estimates (means) as the paper's sentences do; the intervals
beside them say how far that can be trusted at the number of seeds run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ucmesl_cli.config import DEGRADATION_LEVELS
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments.claims import Claim, evaluate_claims
from ucmesl_cli.experiments.evaluate import summarize_results
from ucmesl_cli.experiments.methods import METHODS
from ucmesl_cli.experiments.report_tables import (
    ReportTable,
    archive_records,
    sec75_table,
    switching_records,
    table1_records,
    table1_table,
    table2_records,
    table2_table,
    table3_records,
    table3_table,
    write_table,
)
from ucmesl_cli.storage.hdf5 import attr_value
from ucmesl_cli.storage.results_file import ResultsData, load_results

FIGURES = "figures"
TABLES = "tables"


@dataclass
class StudyFiles:
    """The inputs of a report, sorted by kind."""

    results: list[tuple[Path, ResultsData]] = field(default_factory=list)
    ablation: list[tuple[Path, ResultsData]] = field(default_factory=list)
    archives: list[tuple[Path, Any]] = field(default_factory=list)
    """(path, Archive) of every skills archive."""
    training: list[tuple[str, dict[str, np.ndarray]]] = field(default_factory=list)
    """(label, history) of every stored training history."""


@dataclass
class Report:
    """What :func:`build_report` wrote."""

    markdown: Path
    html: Path
    figures: list[Path]
    tables: list[Path]
    claims: list[Claim]

    def claims_line(self) -> str:
        """``claims: H hold, F fail, N not tested``: the verdicts counted."""
        counts = {v: sum(c.verdict == v for c in self.claims)
                  for v in ("holds", "fails", "not tested")}
        return (f"claims: {counts['holds']} hold, {counts['fails']} fail, "
                f"{counts['not tested']} not tested")


def file_format(path: Path) -> str:
    """The ``format`` root attribute of a ucmesl HDF5 file; a one-line error otherwise."""
    if not path.is_file():
        raise UcmeslError(f"no such file: {path}")
    try:
        with h5py.File(path, "r") as h5:
            return str(attr_value(h5.attrs.get("format", "")))
    except OSError:
        raise UcmeslError(f"{path}: not an HDF5 file") from None


def training_histories(path: Path) -> list[tuple[str, dict[str, np.ndarray]]]:
    """Every training history in ``path``: a policy file's, an archive's trained selector,
    or an ablation file's cached selectors; [] when it holds none."""
    kind = file_format(path)
    if kind == "ucmesl-policy":
        from ucmesl_cli.storage.policy_file import load_policy_file

        data = load_policy_file(path)
        return [(f"{data.algo.upper()} ({path.name})", data.history)] if data.history else []
    if kind == "ucmesl-archive":
        from ucmesl_cli.storage.selector_file import read_selector

        model = read_selector(path)
        return [] if model is None else [(f"selector ({path.name})", model.history)]
    if kind == "ucmesl-results":
        from ucmesl_cli.storage.ablation_file import ABLATION_KIND, load_ablation

        if load_results(path).meta.get("kind") != ABLATION_KIND:
            return []
        _, selectors = load_ablation(path)
        return [(f"selector {key} ({path.name})", m.history) for key, m in selectors.items()]
    raise UcmeslError(f"{path}: not a ucmesl output file (format {kind or 'unknown'!r})")


def read_study(paths: Sequence[Path]) -> StudyFiles:
    """Sort ``paths`` by kind and read them (a one-line error for a foreign file)."""
    from ucmesl_cli.storage.ablation_file import ABLATION_KIND
    from ucmesl_cli.storage.archive_file import load_archive

    study = StudyFiles()
    for p in paths:
        kind = file_format(p)
        if kind == "ucmesl-results":
            data = load_results(p)
            (study.ablation if data.meta.get("kind") == ABLATION_KIND
             else study.results).append((p, data))
        elif kind == "ucmesl-archive":
            study.archives.append((p, load_archive(p)))
        elif kind != "ucmesl-policy":
            raise UcmeslError(f"{p}: not a ucmesl output file (format {kind or 'unknown'!r})")
        study.training += training_histories(p)
    return study


def merge_results(parts: Sequence[tuple[Path, ResultsData]]) -> tuple[dict[str, np.ndarray],
                                                                      float]:
    """The rows of several results files as one table, and their common T_max.

    Raises:
        UcmeslError: the files ran different mission lengths, or two hold the same episode
            (method, family, level, seed).
    """
    t_max = {float(d.meta["t_max"]) for _, d in parts}
    if len(t_max) > 1:
        raise UcmeslError(f"results files ran different mission lengths {sorted(t_max)}")
    keys: set[tuple[str, str, str, int]] = set()
    for p, d in parts:
        r = d.rows
        new = set(zip(r["method"].tolist(), r["family"].tolist(), r["degradation"].tolist(),
                      r["seed"].tolist(), strict=True))
        if keys & new:
            raise UcmeslError(f"{p} repeats episodes of an earlier results file")
        keys |= new
    cols = parts[0][1].rows.keys()
    rows = {c: np.concatenate([d.rows[c] for _, d in parts]) for c in cols}
    return rows, t_max.pop()


FigureMaker = Callable[[StudyFiles, Path], list[tuple[str, Path]]]
"""Draws a study's figures into a folder; returns (title, path) per figure
(``ucmesl_cli.plots.study.study_figures``)."""


def build_report(paths: Sequence[Path], out_dir: Path, *, figures: FigureMaker | None = None,
                 progress: Callable[[str], None] | None = None) -> Report:
    """Read the study's files and write the report folder (see the module docstring).

    Args:
        paths: output files of the study, any kinds, any order.
        out_dir: the folder to write (created; files in it are replaced).
        figures: draws the figures (the plots layer sits above this one and hands its
            function in); None: a report without figures.
        progress: called with a short line before each stage.
    """
    say = progress or (lambda _: None)
    study = read_study(paths)
    if not (study.results or study.ablation or study.archives or study.training):
        raise UcmeslError("nothing to report: no results, ablation, archive or policy file")
    (out_dir / FIGURES).mkdir(parents=True, exist_ok=True)
    (out_dir / TABLES).mkdir(parents=True, exist_ok=True)

    summary = None
    if study.results:
        say("statistics of the evaluation results")
        rows, t_max = merge_results(study.results)
        summary = summarize_results(rows, t_max, list(METHODS))
        summary["t_max"] = t_max
    ablation = None
    if study.ablation:
        say("statistics of the ablation")
        from ucmesl_cli.experiments.ablation import REFERENCE, VARIANTS

        rows, t_max = merge_results(study.ablation)
        ablation = summarize_results(rows, t_max, list(VARIANTS), reference=REFERENCE)
    archives = list(study.archives)

    tables: list[tuple[ReportTable, list[dict[str, Any]]]] = []
    if summary is not None:
        levels = [lv for lv in DEGRADATION_LEVELS
                  if any(r["degradation"] == lv for r in summary["results"])]
        for lv in levels:
            tables.append((table1_table(summary["results"], lv),
                           table1_records(summary["results"], lv)))
        if summary["robustness"]:
            tables.append((table2_table(summary["robustness"]),
                           table2_records(summary["robustness"])))
        sw = switching_records(summary["results"])
        if sw:
            from ucmesl_cli.experiments.report_tables import switching_table

            tables.append((switching_table(sw), sw))
    if ablation is not None:
        tables.append((table3_table(ablation["results"]), table3_records(ablation["results"])))
    if archives:
        recs = archive_records(archives)
        tables.append((sec75_table(recs), recs))
    say("tables")
    table_files: list[Path] = []
    for table, records in tables:
        table_files += write_table(table, records, out_dir / TABLES)
    say("figures")
    drawn = [] if figures is None else figures(study, out_dir / FIGURES)
    claims = evaluate_claims(summary, ablation, [d for _, d in archives])
    say("REPORT.md and report.html")
    from ucmesl_cli.experiments.report_html import write_html, write_markdown

    inputs = [str(p) for p in paths]
    md = write_markdown(out_dir / "REPORT.md", inputs, [t for t, _ in tables], claims,
                        [(title, p.relative_to(out_dir)) for title, p in drawn])
    page = write_html(out_dir / "report.html", inputs, [t for t, _ in tables], claims, drawn)
    return Report(markdown=md, html=page, figures=[p for _, p in drawn], tables=table_files,
                  claims=claims)


__all__ = ["FIGURES", "TABLES", "Report", "StudyFiles", "build_report", "file_format",
           "merge_results", "read_study", "training_histories"]
