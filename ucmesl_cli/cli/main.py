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

from importlib import import_module

from typer.core import TyperGroup
from typer.main import get_command_from_info, get_group_from_info
from typer.models import CommandInfo, TyperInfo

from ucmesl_cli._version import __version__
from ucmesl_cli.errors import UcmeslError

CONTEXT = {"help_option_names": ["-h", "--help"]}

COMMANDS: dict[str, tuple[str, str]] = {
    "normalize": ("ucmesl_cli.cli.evolve_cmd", "normalize"),
    "evolve": ("ucmesl_cli.cli.evolve_cmd", "evolve"),
    "inspect-archive": ("ucmesl_cli.cli.archive_cmd", "inspect_archive"),
    "evaluate": ("ucmesl_cli.cli.evaluate_cmd", "evaluate"),
    "train-baseline": ("ucmesl_cli.cli.train_cmd", "train_baseline"),
    "train-selector": ("ucmesl_cli.cli.selector_cmd", "train_selector"),
    "ablate": ("ucmesl_cli.cli.ablate_cmd", "ablate"),
    "report": ("ucmesl_cli.cli.report_cmd", "report"),
    "reproduce": ("ucmesl_cli.cli.reproduce_cmd", "reproduce"),
    "config": ("ucmesl_cli.cli.config_cmd", "app"),
    "bench": ("ucmesl_cli.cli.bench", "app"),
    "render": ("ucmesl_cli.cli.render", "app"),
    "plot": ("ucmesl_cli.cli.plot_cmd", "app"),
}
"""Subcommand -> (module, attribute): a command function or a ``typer.Typer`` group.

A command's module is imported only when the command is looked up (to run it, or for a
``--help`` that lists it), so ``ucmesl --version`` loads none of the numerical stack."""


class LazyGroup(TyperGroup):
    """The root group: builds each subcommand from :data:`COMMANDS` on first lookup, the
    same way ``app.command`` / ``app.add_typer`` would have built it at start."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [*self.commands, *(n for n in COMMANDS if n not in self.commands)]

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            self.commands[cmd_name] = _build(cmd_name)
        return self.commands.get(cmd_name)


def _build(name: str) -> click.Command:
    module, attr = COMMANDS[name]
    obj = getattr(import_module(module), attr)
    if isinstance(obj, typer.Typer):
        return get_group_from_info(TyperInfo(obj, name=name),
                                   pretty_exceptions_short=app.pretty_exceptions_short,
                                   suggest_commands=app.suggest_commands,
                                   rich_markup_mode=app.rich_markup_mode)
    return get_command_from_info(CommandInfo(name=name, callback=obj),
                                 pretty_exceptions_short=app.pretty_exceptions_short,
                                 rich_markup_mode=app.rich_markup_mode)


app = typer.Typer(
    name="ucmesl",
    cls=LazyGroup,
    help="UC-MESL: a MAP-Elites library of NEAT rescue-navigation skills and its selectors.",
    context_settings=CONTEXT,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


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
    from ucmesl_cli.machine import pin_kernels, quiet_threads

    pin_kernels()  # before any command loads numpy
    quiet_threads()  # before any compiled kernel starts numba's threads
    sys.exit(main())
