"""``ucmesl render``: pictures of generated worlds and episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from ucmesl_cli.cli.common import (
    IMAGE_SUFFIXES,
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
    check_output(output, force, suffixes=IMAGE_SUFFIXES)
    cfg = resolve_config(preset, config)
    path = render_world(generate_world(family, seed, cfg), output)
    typer.echo(str(path))


@app.command("episode")
def episode(
    family: Annotated[str, typer.Option("--family", help="rubble, flood or urban.")] = "rubble",
    seed: SeedOpt = 0,
    policy: Annotated[str, typer.Option(
        "--policy", help="random, or skill (an elite of --archive).")] = "random",
    archive: Annotated[Path | None, typer.Option("--archive", help="Skill archive (.h5).")
                       ] = None,
    cell: Annotated[str | None, typer.Option(
        "--cell", help="Elite cell I,J,K (default: the best elite).")] = None,
    degradation: Annotated[str, typer.Option("--degradation", help="none, low, medium, high.")
                           ] = "low",
    output: OutOpt = Path("episode.png"),
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    force: ForceOpt = False,
) -> None:
    """One episode: ground truth beside the robot's belief, and the mission state over time."""
    from ucmesl_cli.cli.common import check_level
    from ucmesl_cli.errors import UcmeslError
    from ucmesl_cli.plots.episode import render_episode
    from ucmesl_cli.runtime.episode import random_policy, run_episodes
    from ucmesl_cli.sim.batch import Sensing
    from ucmesl_cli.sim.generate import generate_world

    check_family(family)
    check_level(degradation)
    if policy not in ("random", "skill"):
        raise UcmeslError(f"unknown --policy {policy!r}; choose random or skill")
    if policy == "skill" and archive is None:
        raise UcmeslError("--policy skill needs --archive FILE")
    check_output(output, force, suffixes=IMAGE_SUFFIXES)
    cfg = resolve_config(preset, config)
    world = generate_world(family, seed, cfg)
    if policy == "random":
        act = random_policy(cfg, seed)
    else:
        from ucmesl_cli.cli.common import parse_cell
        from ucmesl_cli.skills.network import NetworkBatch
        from ucmesl_cli.storage.archive_file import read_archive

        data, info = read_archive(archive)
        elites = list(data.archive.elites())
        if not elites:
            raise UcmeslError(f"{archive} holds no elites")
        if cell is None:
            elite = max(elites, key=lambda e: e.quality)
        else:
            elite = data.archive.elite_at(parse_cell(cell, info.grid))
            if elite is None:
                raise UcmeslError(f"cell {cell} of {archive} is empty")
        net = NetworkBatch.from_genomes([elite.genome], v_max=cfg.robot.v_max,
                                        omega_max=cfg.robot.omega_max)

        def act(obs, g, frame):
            return net.forward(obs, np.zeros(len(obs), dtype=np.int64))
    result = run_episodes(cfg, [world], Sensing.for_level(cfg, [world], degradation), act,
                          seed=seed, record=True)
    typer.echo(str(render_episode(world, result, output)))
