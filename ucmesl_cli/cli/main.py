"""The ``ucmesl`` command line: thin typer commands over the library.

Library errors (bad paths, foreign or damaged files, impossible options) become a one-line
``error: ...`` on stderr and a non-zero exit here, at the boundary, and nowhere else.
"""

from __future__ import annotations

import sys

import click
import typer

try:  # recent typer releases vendor their own click
    from typer._click import exceptions as _typer_click
except ImportError:  # pragma: no cover - older typer uses click itself
    _typer_click = click.exceptions

from ucmesl_cli import __version__
from ucmesl_cli.cli import (
    ablate_cmd,
    archive_cmd,
    bench,
    config_cmd,
    evaluate_cmd,
    evolve_cmd,
    plot_cmd,
    render,
    selector_cmd,
    train_cmd,
)
from ucmesl_cli.errors import UcmeslError

CONTEXT = {"help_option_names": ["-h", "--help"]}

app = typer.Typer(
    name="ucmesl",
    help="UC-MESL: a MAP-Elites library of NEAT rescue-navigation skills and its selectors.",
    context_settings=CONTEXT,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
app.add_typer(config_cmd.app, name="config")
app.add_typer(bench.app, name="bench")
app.add_typer(render.app, name="render")
app.add_typer(plot_cmd.app, name="plot")
app.command("normalize")(evolve_cmd.normalize)
app.command("evolve")(evolve_cmd.evolve)
app.command("inspect-archive")(archive_cmd.inspect_archive)
app.command("evaluate")(evaluate_cmd.evaluate)
app.command("train-baseline")(train_cmd.train_baseline)
app.command("train-selector")(selector_cmd.train_selector)
app.command("ablate")(ablate_cmd.ablate)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ucmesl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """UC-MESL command line."""


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    try:
        result = app(args=argv, prog_name="ucmesl", standalone_mode=False)
    except (click.exceptions.UsageError, _typer_click.UsageError) as exc:
        typer.echo(f"error: {' '.join(exc.format_message().split())}", err=True)
        return 2
    except (click.exceptions.Abort, typer.Abort):
        typer.echo("error: aborted", err=True)
        return 130
    except UcmeslError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 1
    except KeyboardInterrupt:
        typer.echo("error: interrupted", err=True)
        return 130
    return result if isinstance(result, int) else 0


def entry() -> None:
    """``ucmesl`` console script."""
    sys.exit(main())
