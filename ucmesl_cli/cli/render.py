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


PolicyOpt = Annotated[str, typer.Option(
    "--policy", help="random; skill (one elite of --archive, --cell); or a method of "
    "`evaluate`: rule, learned (--archive with a trained selector), best-elite, "
    "random-elite, frontier-pid, single-neat (--single), ppo (--ppo), sac (--sac).")]
ArchiveOpt = Annotated[Path | None, typer.Option("--archive", help="Skill archive (.h5).")]
SingleOpt = Annotated[Path | None, typer.Option("--single", help="`evolve --mode single` "
                                                "archive (single-neat).")]
PpoOpt = Annotated[Path | None, typer.Option("--ppo", help="PPO policy file (ppo).")]
SacOpt = Annotated[Path | None, typer.Option("--sac", help="SAC policy file (sac).")]
LevelOpt = Annotated[str, typer.Option("--degradation", help="none, low, medium, high.")]
FamilyOpt = Annotated[str, typer.Option("--family", help="rubble, flood or urban.")]
EPISODE_SUFFIXES = (".png", ".pdf", ".svg", ".gif", ".mp4")


def _run_policy(policy: str, *, family: str, seed: int, degradation: str, cfg,
                archive: Path | None, cell: str | None, single: Path | None,
                ppo: Path | None, sac: Path | None):
    """Run one recorded episode; returns (world, result, controller, label)."""
    from ucmesl_cli.config import DEGRADATION_LEVELS, FAMILIES
    from ucmesl_cli.errors import UcmeslError
    from ucmesl_cli.experiments.methods import METHODS, GroupContext, resolve_methods
    from ucmesl_cli.mission.controllers import ControllerSpec, build_controller
    from ucmesl_cli.mission.mission import Mission, run_mission
    from ucmesl_cli.sim.batch import Sensing
    from ucmesl_cli.sim.generate import generate_world

    if policy not in ("random", "skill", *METHODS):
        raise UcmeslError(f"unknown --policy {policy!r}; choose random, skill or one of "
                          f"{', '.join(METHODS)}")
    world = generate_world(family, seed, cfg)
    label = policy
    if policy == "random":
        spec = ControllerSpec(kind="random")
    elif policy == "skill":
        from ucmesl_cli.cli.common import parse_cell
        from ucmesl_cli.storage.archive_file import load_archive

        if archive is None:
            raise UcmeslError("--policy skill needs --archive FILE")
        data = load_archive(archive)
        info = data.info
        elites = list(data.elites())
        if not elites:
            raise UcmeslError(f"{archive} holds no elites")
        if cell is None:
            elite = max(elites, key=lambda e: e.quality)
        else:
            elite = data.elite_at(parse_cell(cell, info.grid))
            if elite is None:
                raise UcmeslError(f"cell {cell} of {archive} is empty")
        spec = ControllerSpec(kind="skills", genomes=[elite.genome],
                              rows=np.zeros(1, dtype=np.int64))
        label = f"skill at cell {tuple(int(c) for c in elite.cell)}"
    else:
        resolved = resolve_methods([policy], {"archive": archive, "single": single,
                                              "ppo": ppo, "sac": sac})
        ctx = GroupContext(cfg=cfg, family=family, level=degradation, n=1,
                           stream=(FAMILIES.index(family), DEGRADATION_LEVELS.index(degradation),
                                   0), models=resolved.models)
        spec = METHODS[policy].build(ctx)
        label = METHODS[policy].label
    mission = Mission(cfg, [world], Sensing.for_level(cfg, [world], degradation), seed=seed,
                      record=True)
    controller = build_controller(spec, cfg, 1)
    if hasattr(controller, "keep_trace"):  # a switching controller: keep the running skill
        controller.keep_trace = True
    return world, run_mission(mission, controller), controller, label


@app.command("episode")
def episode(
    family: FamilyOpt = "rubble",
    seed: SeedOpt = 0,
    policy: PolicyOpt = "random",
    archive: ArchiveOpt = None,
    cell: Annotated[str | None, typer.Option(
        "--cell", help="Elite cell I,J,K of --policy skill (default: the best elite).")] = None,
    single: SingleOpt = None,
    ppo: PpoOpt = None,
    sac: SacOpt = None,
    degradation: LevelOpt = "low",
    frames: Annotated[int, typer.Option(
        "--frames", help="Frames of an animation (>= 2).")] = 60,
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="Picture (.png, .pdf, .svg) or animation (.gif; .mp4 with "
        "ffmpeg on PATH).")] = Path("episode.png"),
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    force: ForceOpt = False,
) -> None:
    """One episode: ground truth beside the robot's belief and the mission state over time,
    or (-o *.gif, *.mp4) an animation of it."""
    from ucmesl_cli.cli.common import check_level
    from ucmesl_cli.errors import UcmeslError

    check_family(family)
    check_level(degradation)
    check_output(output, force, suffixes=EPISODE_SUFFIXES)
    if frames < 2:
        raise UcmeslError(f"--frames must be >= 2, got {frames}")
    animated = output.suffix.lower() in (".gif", ".mp4")
    if output.suffix.lower() == ".mp4":
        from ucmesl_cli.plots.animation import mp4_unavailable

        problem = mp4_unavailable()
        if problem:  # before the episode runs
            raise UcmeslError(f"cannot write {output}: {problem}")
    cfg = resolve_config(preset, config)
    world, result, controller, label = _run_policy(
        policy, family=family, seed=seed, degradation=degradation, cfg=cfg, archive=archive,
        cell=cell, single=single, ppo=ppo, sac=sac)
    if animated:
        from ucmesl_cli.plots.animation import render_animation

        skills = controller.trace() if getattr(controller, "keep_trace", False) else None
        path = render_animation(world, result, output, frames=frames, skill_trace=skills,
                                title=f"{family} seed {seed}, {degradation}, {label}")
    else:
        from ucmesl_cli.plots.episode import render_episode

        path = render_episode(world, result, output, level=degradation, policy=label)
    typer.echo(str(path))


@app.command("skill-usage", short_help="Figure 1 (Sec. 7.9) of one episode it runs.")
def skill_usage(
    family: FamilyOpt = "rubble",
    seed: SeedOpt = 0,
    policy: Annotated[str, typer.Option("--policy", help="rule or learned.")] = "learned",
    archive: Annotated[Path, typer.Option("--archive", help="Skill archive (.h5).")
                       ] = Path("skills.h5"),
    degradation: LevelOpt = "low",
    window: Annotated[float, typer.Option("--window", help="Sliding window of the top "
                                          "panel in s.")] = 20.0,
    output: Annotated[Path, typer.Option("-o", "--output", help="Figure (.png, .pdf, .svg).")
                      ] = Path("skill-usage.png"),
    preset: PresetOpt = None,
    config: ConfigOpt = None,
    force: ForceOpt = False,
) -> None:
    """Figure 1 (Sec. 7.9) of one episode: time share per behaviour region, v_max and
    H_global, h_t with h_crit, confirmations and Rule 1 overrides."""
    from ucmesl_cli.cli.common import check_level
    from ucmesl_cli.errors import UcmeslError
    from ucmesl_cli.plots.skill_usage import render_skill_usage

    check_family(family)
    check_level(degradation)
    if policy not in ("rule", "learned"):
        raise UcmeslError(f"--policy must be rule or learned (a switching selector), got "
                          f"{policy!r}")
    if window <= 0:
        raise UcmeslError(f"--window must be > 0, got {window}")
    check_output(output, force, suffixes=(".png", ".pdf", ".svg"))
    cfg = resolve_config(preset, config)
    world, result, controller, label = _run_policy(
        policy, family=family, seed=seed, degradation=degradation, cfg=cfg, archive=archive,
        cell=None, single=None, ppo=None, sac=None)
    confirmations = [float(c[3]) for c in result.robot.confirmed if c[0] == 0]
    path = render_skill_usage(controller.trace(), output, h_crit=cfg.selector.h_crit,
                              confirmations=confirmations, window_s=window,
                              title=f"{family} seed {seed}, {degradation}, {label}")
    typer.echo(str(path))
