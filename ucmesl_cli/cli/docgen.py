"""``docs/cli.md`` from the typer app: every command's ``--help`` page, in the tree's order.

Run ``python -m ucmesl_cli.cli.docgen`` to rewrite ``docs/cli.md`` (``--check`` exits 1 when
it is out of date). The pages are the ones ``ucmesl ... --help`` prints in an 80-column
terminal; ``tests/cli/test_cli_docs.py`` fails when the file is not current.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from collections.abc import Iterator
from pathlib import Path

from typer.main import get_command

from ucmesl_cli.cli.main import app, main

WIDTH = 80
"""Terminal width the help pages are formatted for."""
DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"

HEADER = """\
# Command line reference

Every command's `--help`, generated from the typer app by
`python -m ucmesl_cli.cli.docgen` (do not edit by hand; a test fails when this file is not
current). The README's command table is the short form.
"""


def command_paths() -> list[tuple[str, ...]]:
    """Every command and group below the root, depth first in the order ``--help`` lists
    them: ``("evolve",)``, ``("plot",)``, ``("plot", "archive")``, ..."""

    def walk(group, prefix: tuple[str, ...]) -> Iterator[tuple[str, ...]]:
        for name in group.list_commands(None):
            cmd = group.get_command(None, name)
            if cmd is None or getattr(cmd, "hidden", False):
                continue
            path = (*prefix, name)
            yield path
            if hasattr(cmd, "list_commands"):
                yield from walk(cmd, path)

    return list(walk(get_command(app), ()))


def leaf_paths() -> list[tuple[str, ...]]:
    """The commands that run something (groups left out)."""
    paths = command_paths()
    return [p for p in paths if not any(q[: len(p)] == p and q != p for q in paths)]


def help_page(path: tuple[str, ...]) -> str:
    """What ``ucmesl PATH --help`` prints at :data:`WIDTH` columns."""
    out = io.StringIO()
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(WIDTH)
    try:
        with contextlib.redirect_stdout(out):
            rc = main([*path, "--help"])
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    if rc != 0:
        raise RuntimeError(f"ucmesl {' '.join(path)} --help exited {rc}")
    return out.getvalue().rstrip() + "\n"


def render(pages: dict[tuple[str, ...], str] | None = None) -> str:
    """The text of ``docs/cli.md`` (``pages``: :func:`help_page` of the root and of every
    command path, if already computed)."""
    parts = [HEADER]
    for path in [(), *command_paths()]:
        title = " ".join(("ucmesl", *path))
        page = pages[path] if pages is not None else help_page(path)
        parts.append(f"\n## `{title}`\n\n```text\n{page}```\n")
    return "".join(parts)


def _main(argv: list[str]) -> int:
    text = render()
    if "--check" in argv:
        current = DOC.read_text() if DOC.exists() else ""
        if current != text:
            print(f"{DOC.name} is out of date: run python -m ucmesl_cli.cli.docgen",
                  file=sys.stderr)
            return 1
        return 0
    DOC.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
