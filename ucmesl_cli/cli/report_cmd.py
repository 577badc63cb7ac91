"""``ucmesl report``: tables, figures and the paper's claims from a study's output files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ucmesl_cli.errors import UcmeslError


def report(
    files: Annotated[list[Path], typer.Argument(
        help="Output files: results of `evaluate`, the file of `ablate`, skills archives, "
             "PPO/SAC policy files (any order).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Report folder (created).")
                      ] = Path("report"),
    force: Annotated[bool, typer.Option(
        "--force", help="Write into a folder that already holds a report.")] = False,
) -> None:
    """Write REPORT.md, a self-contained report.html, figures/ and tables/ (CSV, LaTeX):
    Tables 1-3, Sec. 7.5 and 7.9 beside the paper's values, and a verdict per claim."""
    from ucmesl_cli.experiments.report import build_report
    from ucmesl_cli.plots.study import study_figures

    if output.exists() and not output.is_dir():
        raise UcmeslError(f"output {output} is a file; -o names a folder")
    if (output / "REPORT.md").exists() and not force:
        raise UcmeslError(f"{output} already holds a report (pass --force to replace it)")
    parent = output.parent if str(output.parent) else Path(".")
    if not parent.is_dir():
        raise UcmeslError(f"output folder's parent does not exist: {parent}")
    result = build_report(files, output, figures=study_figures,
                          progress=lambda line: typer.echo(f"report: {line}", err=True))
    typer.echo(result.claims_line(), err=True)
    typer.echo(str(result.markdown))
    typer.echo(str(result.html))
