"""docs/cli.md is the typer app's help as it is now, and the README's command table lists every
command with options the command has."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ucmesl_cli.cli import docgen

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def pages() -> dict[tuple[str, ...], str]:
    return {path: docgen.help_page(path) for path in [(), *docgen.command_paths()]}


def _readme_rows() -> dict[tuple[str, ...], str]:
    """README command table: command path -> the row's first cell."""
    rows = {}
    for line in (ROOT / "README.md").read_text().splitlines():
        m = re.match(r"\| `ucmesl ([^`]*)` \|", line)
        if m:
            words = []
            for token in m.group(1).split():
                if not re.fullmatch(r"[a-z][a-z-]*", token):
                    break
                words.append(token)
            rows[tuple(words)] = m.group(1)
    return rows


def test_docs_cli_md_is_current(pages):
    current = docgen.DOC.read_text()
    assert current == docgen.render(pages), (
        "docs/cli.md is out of date: run python -m ucmesl_cli.cli.docgen")


def test_every_command_and_group_has_a_section_in_docs_cli_md(pages):
    text = docgen.DOC.read_text()
    for path in pages:
        assert f"## `{' '.join(('ucmesl', *path))}`" in text


def test_readme_table_lists_every_command_and_only_real_options(pages):
    rows = _readme_rows()
    leaves = docgen.leaf_paths()
    missing = [" ".join(p) for p in leaves if p not in rows]
    assert not missing, f"commands missing from the README table: {missing}"
    unknown = [" ".join(p) for p in rows if not p or p not in pages]
    assert not unknown, f"README table rows that are not commands: {unknown}"
    for path, cell in rows.items():
        for flag in re.findall(r"(?<![\w-])--?[a-z][a-z0-9-]*", cell):
            assert re.search(rf"(?<![\w-]){re.escape(flag)}\b", pages[path]), (
                f"README lists {flag} for ucmesl {' '.join(path)}, which --help does not have")


def test_leaf_paths_leave_out_groups():
    leaves = docgen.leaf_paths()
    assert ("plot", "archive") in leaves and ("evolve",) in leaves
    assert ("plot",) not in leaves
