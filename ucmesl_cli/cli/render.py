"""``ucmesl render``: pictures of generated worlds and episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ucmesl_cli.cli.common import (
    ConfigOpt,
    PresetOpt,
    SeedOpt,
    check_family,
    check_output,
    resolve_config,
)

app = typer.Typer(help="Render worlds and episodes.", no_args_is_help=True,
                  context_settings={"help_option_names": ["-h", "--help"]})

OutOpt = Annotated[Path, typer.Option("-o", "--output", help="Image file (.png, .pdf, .svg).")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Overwrite an existing output file.")]


@app.command("world")
def world(
    family: Annotated[str, typer.Option("--family", help="rubble, flood or urban.")] = "rubble",
    seed: SeedOpt = 0,
    output: OutOpt = Path("world.png"),
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    force: ForceOpt = False,
) -> None:
    """Draw a generated world: walls, rubble, water, hazards, victims, start pose."""
    from ucmesl_cli.plots.world import render_world
    from ucmesl_cli.sim.generate import generate_world

    check_family(family)
    check_output(output, force)
    cfg = resolve_config(preset, config)
    path = render_world(generate_world(family, seed, cfg), output)
    typer.echo(str(path))
