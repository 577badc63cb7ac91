"""The root command loads its subcommands lazily: ``--version`` and ``--help`` stay light, and
every command's help is the one an eagerly built typer app gives."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import pytest
import typer

from ucmesl_cli.cli.main import COMMANDS, main

HEAVY = ("torch", "stable_baselines3", "gtsam", "numba", "scipy", "pymunk")


def _modules_after(args: list[str]) -> tuple[int, list[str]]:
    """Run ``main(args)`` in a fresh interpreter; the heavy modules it imported."""
    code = ("import contextlib, io, json, sys\n"
            "from ucmesl_cli.cli.main import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            f"    rc = main({args!r})\n"
            f"print(json.dumps([rc, sorted(m for m in {HEAVY!r} if m in sys.modules)]))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, timeout=120)
    rc, mods = json.loads(proc.stdout.strip().splitlines()[-1])
    return rc, mods


@pytest.mark.parametrize("args", [["--version"], ["--help"], ["evolve", "--help"],
                                  ["evaluate", "--help"], ["train-baseline", "--help"]])
def test_version_and_help_leave_the_numerical_stack_unloaded(args):
    rc, mods = _modules_after(args)
    assert rc == 0
    assert mods == []


def _eager_app() -> typer.Typer:
    """The root app built the plain typer way, every module imported up front."""
    from ucmesl_cli.cli import main as cli_main

    app = typer.Typer(name="ucmesl", help=cli_main.app.info.help, context_settings=cli_main.CONTEXT,
                      no_args_is_help=True, add_completion=False,
                      pretty_exceptions_enable=False, rich_markup_mode=None)
    for name, (module, attr) in COMMANDS.items():
        obj = getattr(importlib.import_module(module), attr)
        if isinstance(obj, typer.Typer):
            app.add_typer(obj, name=name)
        else:
            app.command(name)(obj)
    app.callback()(cli_main.app.registered_callback.callback)
    return app


def _help_pages(run) -> dict[str, str]:
    """``--help`` of the root, of every command and of every group's subcommands."""
    pages = {"": run(["--help"])}
    for name, (module, attr) in COMMANDS.items():
        pages[name] = run([name, "--help"])
        obj = getattr(importlib.import_module(module), attr)
        if isinstance(obj, typer.Typer):
            for info in obj.registered_commands:
                pages[f"{name} {info.name}"] = run([name, info.name, "--help"])
    return pages


def test_every_help_page_matches_the_eager_app(capsys):
    def lazy(args):
        assert main(args) == 0
        return capsys.readouterr().out

    eager_app = _eager_app()

    def eager(args):
        assert eager_app(args=args, prog_name="ucmesl", standalone_mode=False) in (0, None)
        return capsys.readouterr().out

    lazy_pages, eager_pages = _help_pages(lazy), _help_pages(eager)
    assert lazy_pages.keys() == eager_pages.keys()
    assert len(lazy_pages) > len(COMMANDS)
    for key, page in lazy_pages.items():
        assert page == eager_pages[key], key
        assert "-h, --help" in page


def test_root_help_lists_every_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    listed = out.split("Commands:", 1)[1]
    for name in COMMANDS:
        assert f"\n  {name} " in listed


def test_unknown_command_is_a_one_line_error(capsys):
    assert main(["no-such-command"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "no-such-command" in err
