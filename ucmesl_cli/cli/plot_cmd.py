"""``ucmesl plot``: figures from output files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ucmesl_cli.cli.common import IMAGE_SUFFIXES, check_output

app = typer.Typer(help="Figures from output files.", no_args_is_help=True,
                  context_settings={"help_option_names": ["-h", "--help"]})


@app.command("archive")
def archive(
    path: Annotated[Path, typer.Argument(help="A skills archive (.h5).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Image file.")
                      ] = Path("archive.png"),
    force: Annotated[bool, typer.Option("--force", help="Overwrite the output.")] = False,
) -> None:
    """Best elite quality over each pair of descriptor axes, and coverage / QD growth."""
    from ucmesl_cli.plots.archive import render_archive
    from ucmesl_cli.storage.archive_file import read_archive

    check_output(output, force, suffixes=IMAGE_SUFFIXES)
    typer.echo(str(render_archive(read_archive(path)[0], output)))
