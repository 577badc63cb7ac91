"""The commands stay thin (``docs/architecture.md``, "Packages"): each command function of
``ucmesl_cli/cli/*.py``, its typer option signature and docstring included, is at most
:data:`MAX_LINES` lines; the work is a job of the library.

A command is a function that :data:`ucmesl_cli.cli.main.COMMANDS` names, or one registered
with ``@app.command(...)`` on a typer group. The files are read with ``ast``, so nothing is
imported.
"""

from __future__ import annotations

import ast
from pathlib import Path

import ucmesl_cli.cli
from ucmesl_cli.cli.main import COMMANDS

CLI = Path(ucmesl_cli.cli.__file__).parent
MAX_LINES = 60


def _is_command_decorator(node: ast.expr) -> bool:
    target = node.func if isinstance(node, ast.Call) else node
    return isinstance(target, ast.Attribute) and target.attr == "command"


def command_lengths() -> dict[str, int]:
    """``module.py::function`` -> its lines, for every command function of the CLI."""
    named = {(module.rsplit(".", 1)[-1], attr) for module, attr in COMMANDS.values()}
    out = {}
    for path in sorted(CLI.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in tree.body:
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            if (path.stem, node.name) in named or any(
                    _is_command_decorator(d) for d in node.decorator_list):
                out[f"{path.name}::{node.name}"] = node.end_lineno - node.lineno + 1
    return out


def test_the_scan_finds_the_commands():
    found = command_lengths()
    for name in ("evolve_cmd.py::evolve", "reproduce_cmd.py::reproduce", "ablate_cmd.py::ablate",
                 "plot_cmd.py::archive", "bench.py::sim", "render.py::episode"):
        assert name in found, name
    assert len(found) >= len(COMMANDS)


def test_every_command_is_at_most_60_lines():
    long = {name: n for name, n in command_lengths().items() if n > MAX_LINES}
    assert not long, (f"commands over {MAX_LINES} lines (move the work into a job of the "
                      f"library): {long}")


def test_a_long_command_is_caught():
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    tree = ast.parse(f"@app.command('long')\ndef long() -> None:\n{body}\n")
    (node,) = tree.body
    assert _is_command_decorator(node.decorator_list[0])
    assert node.end_lineno - node.lineno + 1 > MAX_LINES
