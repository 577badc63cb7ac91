"""``ucmesl inspect-archive``: what is in a skills.h5 (the Sec. 7.5 table).

The command reads the archive with :func:`ucmesl_cli.storage.archive_file.load_archive` (the
function the Python API re-exports as ``ucmesl_cli.load_archive``), imported when the command
runs so that ``ucmesl --version`` does not load it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ucmesl_cli.cli.common import JsonOpt, echo_json, parse_cell

if TYPE_CHECKING:
    from ucmesl_cli.storage.archive_file import Archive


def summarize(path: Path) -> tuple[dict[str, Any], Archive]:
    """The inspect-archive report of ``path`` (validated first) and the loaded archive."""
    import numpy as np

    from ucmesl_cli.experiments.statistics import qd_offset
    from ucmesl_cli.skills.skill_types import distribution
    from ucmesl_cli.storage.archive_file import load_archive
    from ucmesl_cli.storage.selector_file import read_selector

    archive = load_archive(path)
    selector = read_selector(path)
    info = archive.info
    grid = archive.grid
    cells = archive.cells
    offset = qd_offset(archive.quality, archive.history, info.cells)
    fill = {name: np.bincount(cells[:, d], minlength=grid[d]).tolist()
            for d, name in enumerate(("rho", "eta", "kappa"))}
    report = {
        "path": str(path),
        "format_version": info.format_version,
        "ucmesl_version": info.ucmesl_version,
        "created": info.created,
        "mode": archive.mode,
        "iterations": info.iterations,
        "grid": list(grid),
        "cells": info.cells,
        "filled": info.filled,
        "coverage": info.coverage,
        "qd_score": info.qd_score,
        "qd_offset": offset,
        "qd_score_offset": info.qd_score - offset * info.filled,
        "mean_q": info.mean_q,
        "max_q": info.max_q,
        "min_q": info.min_q,
        "mean_hidden_nodes": info.mean_hidden_nodes,
        "mean_connections": info.mean_enabled_connections,
        "skill_types": distribution(archive.skill_types()),
        "fill_per_dimension": fill,
        "normalization": archive.normalization,
        "history_rows": info.history_rows,
        "selector": None if selector is None else {
            "trained_steps": selector.trained_steps, "target_steps": selector.target_steps},
    }
    return report, archive


def inspect_archive(
    archive: Annotated[Path, typer.Argument(help="A skills archive (.h5).")],
    cell: Annotated[str | None, typer.Option("--cell", help="Show one elite: I,J,K.")] = None,
    json_out: JsonOpt = False,
) -> None:
    """Summarise a skill archive: coverage, QD-score, quality, sizes, skill types."""
    from rich.console import Console
    from rich.table import Table

    report, loaded = summarize(archive)
    if cell is not None:
        elite = loaded.elite(parse_cell(cell, loaded.grid))
        g = elite.genome
        detail = {"cell": list(elite.cell), "descriptor": elite.descriptor.tolist(),
                  "quality": elite.quality, "metrics": elite.metrics,
                  "hidden_nodes": g.n_hidden, "connections": g.n_enabled,
                  "genes": int(len(g.conns))}
        if json_out:
            echo_json(detail)
            return
        table = Table(title=f"elite at cell {tuple(elite.cell)}")
        table.add_column("field")
        table.add_column("value", justify="right")
        for k, v in detail.items():
            if k != "metrics":
                table.add_row(k, str(v))
        for k, v in elite.metrics.items():
            table.add_row(k, f"{v:.4g}")
        Console().print(table)
        return
    if json_out:
        echo_json(report)
        return
    console = Console()
    table = Table(title=f"{archive} ({report['mode']}, {report['iterations']} iterations)")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_row("archive coverage", f"{report['coverage']:.1%} "
                  f"({report['filled']}/{report['cells']})")
    for key, label in (("qd_score", "QD-score (plain sum)"),
                       ("qd_score_offset", f"QD-score (offset {report['qd_offset']:g})"),
                       ("mean_q", "mean elite quality"),
                       ("max_q", "max elite quality"), ("min_q", "min elite quality"),
                       ("mean_hidden_nodes", "mean hidden nodes"),
                       ("mean_connections", "mean connections")):
        table.add_row(label, f"{report[key]:.3f}")
    for name, frac in report["skill_types"].items():
        table.add_row(f"  {name.replace('_', ' ')}", f"{frac:.0%}")
    console.print(table)
    for name, counts in report["fill_per_dimension"].items():
        console.print(f"filled cells per {name} bin: {counts}")
