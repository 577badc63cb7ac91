"""``ucmesl plot``: figures from output files.

Every figure goes to ``-o``; its suffix picks the format: ``.png`` (200 dpi unless
``--dpi``), or vector ``.pdf`` / ``.svg``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ucmesl_cli.cli.common import check_output
from ucmesl_cli.errors import UcmeslError

app = typer.Typer(help="Figures from output files (.png, .pdf or .svg by the suffix of -o).",
                  no_args_is_help=True,
                  context_settings={"help_option_names": ["-h", "--help"]})

FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
ForceOpt = Annotated[bool, typer.Option("--force", help="Overwrite the output.")]
DpiOpt = Annotated[int, typer.Option("--dpi", help="Resolution of a PNG (>= 50).")]
OffsetOpt = Annotated[float | None, typer.Option(
    "--qd-offset", help="QD-score offset subtracted per elite (default: a lower bound of "
    "every Q the archive held, rounded down; pass one value to compare runs).")]


def _out(output: Path, force: bool, dpi: int) -> Path:
    if dpi < 50:
        raise UcmeslError(f"--dpi must be >= 50, got {dpi}")
    return check_output(output, force, suffixes=FIGURE_SUFFIXES)


@app.command("archive")
def archive(
    path: Annotated[Path, typer.Argument(help="A skills archive (.h5).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Figure (.png, .pdf, .svg).")
                      ] = Path("archive.png"),
    qd_offset: OffsetOpt = None,
    dpi: DpiOpt = 200,
    force: ForceOpt = False,
) -> None:
    """Best elite Q over each pair of descriptor axes (colour clipped to p2-p98) and
    coverage / QD-score growth (plain and offset)."""
    from ucmesl_cli.plots.archive import render_archive
    from ucmesl_cli.storage.archive_file import load_archive

    _out(output, force, dpi)
    typer.echo(str(render_archive(load_archive(path), output, dpi=dpi, offset=qd_offset)))


@app.command("growth")
def growth(
    paths: Annotated[list[Path], typer.Argument(help="Skills archives (.h5), one per run.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Figure (.png, .pdf, .svg).")
                      ] = Path("growth.png"),
    qd_offset: OffsetOpt = None,
    dpi: DpiOpt = 200,
    force: ForceOpt = False,
) -> None:
    """Coverage and offset QD-score against iteration for several archives, with the mean
    ± std over runs (Sec. 7.10); one offset for all, so the runs compare."""
    from ucmesl_cli.plots.archive import render_growth
    from ucmesl_cli.storage.archive_file import load_archive

    _out(output, force, dpi)
    runs = [(p.stem, load_archive(p)) for p in paths]
    typer.echo(str(render_growth(runs, output, dpi=dpi, offset=qd_offset)))


@app.command("results")
def results(
    path: Annotated[Path, typer.Argument(help="A results file of `ucmesl evaluate` (.h5).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Figure (.png, .pdf, .svg).")
                      ] = Path("results.png"),
    metrics: Annotated[str, typer.Option(
        "--metrics", help="Comma-separated metrics, one row of panels each.")
                       ] = "victims,ttfv,coverage",
    dpi: DpiOpt = 200,
    force: ForceOpt = False,
) -> None:
    """Victims, TTFV and coverage against sensing degradation per method, with 95%
    bootstrap bands, one column per family."""
    from ucmesl_cli.plots.results import render_results
    from ucmesl_cli.storage.results_file import EPISODE_KEYS, load_results

    chosen = [m.strip() for m in metrics.split(",") if m.strip()]
    bad = [m for m in chosen if m not in EPISODE_KEYS]
    if not chosen or bad:
        raise UcmeslError(f"unknown --metrics {', '.join(bad) or '(none)'}; choose from "
                          "victims, ttfv, coverage, hazard, collisions, ...")
    _out(output, force, dpi)
    typer.echo(str(render_results(load_results(path), output, dpi=dpi, metrics=chosen)))


@app.command("ablation")
def ablation(
    path: Annotated[Path, typer.Argument(help="The output of `ucmesl ablate` (.h5).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Figure (.png, .pdf, .svg).")
                      ] = Path("ablation.png"),
    dpi: DpiOpt = 200,
    force: ForceOpt = False,
) -> None:
    """Table 3 as bars: every variant's mean and 95% CI per metric, the paper's values as
    ticks."""
    from ucmesl_cli.experiments.ablation import LABELS
    from ucmesl_cli.plots.results import render_ablation
    from ucmesl_cli.storage.ablation_file import load_ablation

    _out(output, force, dpi)
    data, _ = load_ablation(path)
    typer.echo(str(render_ablation(data, output, dpi=dpi, labels=LABELS)))


@app.command("training")
def training(
    paths: Annotated[list[Path], typer.Argument(
        help="Files with a training history: a skills archive with a trained selector, a "
             "PPO/SAC policy file, or an ablation file (its selectors).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Figure (.png, .pdf, .svg).")
                      ] = Path("training.png"),
    dpi: DpiOpt = 200,
    force: ForceOpt = False,
) -> None:
    """Mean reward and mean victims against environment steps of every training history
    stored in the files."""
    from ucmesl_cli.experiments.report import training_histories
    from ucmesl_cli.plots.results import render_training

    _out(output, force, dpi)
    runs = [run for p in paths for run in training_histories(p)]
    if not runs:
        raise UcmeslError("none of the files holds a training history")
    typer.echo(str(render_training(runs, output, dpi=dpi)))


@app.command("skill-usage",
             short_help="Figure 1 (Sec. 7.9) of an episode stored by `evaluate --trace`.")
def skill_usage(
    path: Annotated[Path, typer.Argument(help="A results file of `ucmesl evaluate --trace`.")],
    method: Annotated[str, typer.Option(
        "--method", help="A switching method of the file: learned, rule (or an ablation "
        "variant).")] = "learned",
    episode: Annotated[int, typer.Option(
        "--episode", help="Episode index in its (method, family, level) group.")] = 0,
    family: Annotated[str | None, typer.Option(
        "--family", help="rubble, flood or urban (default: the first the file holds).")
                      ] = None,
    degradation: Annotated[str | None, typer.Option(
        "--degradation", help="none, low, medium or high (default: low if the file holds "
        "it, else its first level).")] = None,
    window: Annotated[float, typer.Option("--window", help="Sliding window of the top "
                                          "panel in s.")] = 20.0,
    output: Annotated[Path, typer.Option("-o", "--output", help="Figure (.png, .pdf, .svg).")
                      ] = Path("skill-usage.png"),
    dpi: DpiOpt = 200,
    force: ForceOpt = False,
) -> None:
    """Figure 1 (Sec. 7.9) of one stored episode: time share per behaviour region, v_max
    and H_global, h_t with h_crit, confirmations, Rule 1 overrides and (rule selector) the
    rule that chose the running skill."""
    from ucmesl_cli.cli.common import check_family, check_level
    from ucmesl_cli.config import config_from_json
    from ucmesl_cli.plots.skill_usage import render_skill_usage, results_episode
    from ucmesl_cli.storage.results_file import load_results

    if family is not None:
        check_family(family)
    if degradation is not None:
        check_level(degradation)
    if window <= 0:
        raise UcmeslError(f"--window must be > 0, got {window}")
    _out(output, force, dpi)
    data = load_results(path)
    trace, confirmations, title = results_episode(data, path, method=method, episode=episode,
                                                  family=family, level=degradation)
    h_crit = config_from_json(data.config_json).selector.h_crit
    typer.echo(str(render_skill_usage(trace, output, h_crit=h_crit, confirmations=confirmations,
                                      window_s=window, title=title, dpi=dpi)))
