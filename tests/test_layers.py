"""The package's layers point only down (``docs/architecture.md``, "Layers").

Every module of ``ucmesl_cli`` is read with ``ast``: its imports at module level and inside
functions (relative ones resolved; those under ``if TYPE_CHECKING:`` are for annotations
only and are left out), and every string that names a module of the package (what
``importlib.import_module`` is handed, a registry's ``"module:factory"``, a gymnasium entry
point). Each module belongs to one layer of :data:`LAYERS`; a module may use modules of its
own layer and of the layers below it, never one above, and no chain of uses may lead back
to where it started.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

import ucmesl_cli

PACKAGE = Path(ucmesl_cli.__file__).parent
ROOT = "ucmesl_cli"

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundations", ("_jit", "_version", "errors", "machine", "numerics", "rowsel", "seeds",
                     "streams", "layout", "features", "config", "parallel")),
    ("sim", ("sim",)),
    ("estimation", ("estimation",)),
    ("skills", ("skills",)),
    ("storage", ("storage",)),
    ("mission", ("mission",)),
    ("selectors and baselines", ("selectors", "baselines", "envs")),
    ("qd", ("qd",)),
    ("experiments", ("experiments", "plots", "api", "")),
    ("cli", ("cli",)),
)
"""Bottom to top: layer name and the modules it holds (a package stands for every module in
it; ``""`` is the package's own ``__init__``, the lazy facade of ``docs/api.md``). Why
storage sits between skills and mission: ``docs/architecture.md``, "Layers"."""

MODULE_STRING = re.compile(r"ucmesl_cli(\.[A-Za-z_]\w*)*(:[A-Za-z_][\w.]*)?")
"""A string that names a module of the package (``"module"`` or ``"module:attribute"``)."""


@dataclass(frozen=True)
class Use:
    """Module ``source`` uses module ``target`` at line ``line``."""

    source: str
    target: str
    line: int
    how: str

    def where(self) -> str:
        return f"{module_path(self.source)}:{self.line}"


def module_names() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = (ROOT,) + path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = module_names()


def module_path(name: str) -> str:
    return MODULES[name].relative_to(PACKAGE.parent).as_posix()


def layer_of(module: str) -> int | None:
    """Index in :data:`LAYERS` of the layer holding ``module`` (longest prefix wins)."""
    rel = module.removeprefix(ROOT).removeprefix(".")
    best, best_len = None, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if prefix == "":
                hit = rel == ""
            else:
                hit = rel == prefix or rel.startswith(prefix + ".")
            if hit and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    return best


def _resolve(name: str) -> str | None:
    """The package module ``name`` lands in: itself, or the nearest enclosing module."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in MODULES:
            return candidate
        parts.pop()
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _docstrings(tree: ast.Module) -> set[int]:
    """ids of the string constants that are docstrings (never module names)."""
    out = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list):
            for stmt in body:
                if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) \
                        and isinstance(stmt.value.value, str):
                    out.add(id(stmt.value))
    return out


class _Uses(ast.NodeVisitor):
    def __init__(self, module: str, is_package: bool, docstrings: set[int]) -> None:
        self.module = module
        self.package = module if is_package else module.rpartition(".")[0]
        self.docstrings = docstrings
        self.uses: list[Use] = []

    def _add(self, target: str | None, line: int, how: str) -> None:
        if target is not None and target != self.module:
            self.uses.append(Use(self.module, target, line, how))

    def visit_If(self, node: ast.If) -> None:
        if _is_type_checking(node.test):
            for stmt in node.orelse:
                self.visit(stmt)
            return
        self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if alias.name == ROOT or alias.name.startswith(ROOT + "."):
                self._add(_resolve(alias.name), node.lineno, f"import {alias.name}")

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            base = self.package.split(".")
            if node.level > 1:
                base = base[:-(node.level - 1)]
            source = ".".join(base + ([node.module] if node.module else []))
        else:
            source = node.module or ""
        if not (source == ROOT or source.startswith(ROOT + ".")):
            return
        for alias in node.names:
            sub = f"{source}.{alias.name}"
            target = sub if sub in MODULES else _resolve(source)
            self._add(target, node.lineno, f"from {source} import {alias.name}")

    def visit_Constant(self, node: ast.Constant) -> None:
        if isinstance(node.value, str) and id(node) not in self.docstrings \
                and MODULE_STRING.fullmatch(node.value):
            name = node.value.split(":")[0]
            self._add(_resolve(name), node.lineno, f"names {node.value!r}")


def all_uses() -> list[Use]:
    uses = []
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        visitor = _Uses(name, path.name == "__init__.py", _docstrings(tree))
        visitor.visit(tree)
        uses.extend(visitor.uses)
    return uses


def upward_uses(uses: list[Use]) -> list[str]:
    out = []
    for use in uses:
        lo, hi = layer_of(use.source), layer_of(use.target)
        if lo is not None and hi is not None and hi > lo:
            out.append(f"{use.where()}: {use.source} ({LAYERS[lo][0]}) uses {use.target} "
                       f"({LAYERS[hi][0]}): {use.how}")
    return out


def cycles(uses: list[Use]) -> list[str]:
    """One line per strongly connected group of modules that use one another."""
    graph: dict[str, dict[str, Use]] = {name: {} for name in MODULES}
    for use in uses:
        graph[use.source].setdefault(use.target, use)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []
    counter = 0

    def strongconnect(root: str) -> None:  # iterative Tarjan
        nonlocal counter
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    group = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        group.append(member)
                        if member == node:
                            break
                    if len(group) > 1:
                        groups.append(sorted(group))

    for name in sorted(graph):
        if name not in index:
            strongconnect(name)
    out = []
    for group in groups:
        members = set(group)
        edges = [graph[a][b] for a in group for b in sorted(graph[a]) if b in members]
        out.append("cycle among " + ", ".join(group) + ": "
                   + "; ".join(f"{u.where()} {u.source} -> {u.target}" for u in edges))
    return out


def test_the_picture_in_the_docs_shows_these_layers():
    text = (PACKAGE.parent / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = text.split("## Layers", 1)[1].split("```", 2)[1]
    rows: dict[int, str] = {}
    last = 0
    for line in block.splitlines():
        head = line.split(maxsplit=1)
        if head and head[0].isdigit():
            last = int(head[0])
            rows[last] = head[1] if len(head) > 1 else ""
        elif last in rows:
            rows[last] += " " + line.strip()
    assert sorted(rows) == list(range(1, len(LAYERS) + 1)), sorted(rows)
    for number, (name, prefixes) in enumerate(LAYERS, start=1):
        for prefix in prefixes:
            if prefix:
                assert prefix.split(".")[0] in rows[number], (name, prefix, rows[number])


def test_every_module_has_a_layer():
    missing = [name for name in MODULES if layer_of(name) is None]
    assert not missing, f"modules without a layer in LAYERS: {missing}"


def test_the_scan_sees_every_kind_of_use():
    uses = all_uses()
    assert uses, "the scan found no use at all"
    hows = {use.how.split()[0] for use in uses}
    assert {"import", "from"} <= hows, hows
    # A use inside a function counts as much as one at module level.
    inner = [u for u in uses if u.source == "ucmesl_cli.cli.main"]
    assert inner, "cli.main's subcommand modules are named as strings"


def test_no_module_uses_a_higher_layer():
    bad = upward_uses(all_uses())
    assert not bad, "uses of a higher layer:\n" + "\n".join(bad)


def test_no_import_cycles():
    bad = cycles(all_uses())
    assert not bad, "modules that use one another:\n" + "\n".join(bad)


@pytest.mark.parametrize("source, expected", [
    ("from ucmesl_cli.sim import batch", "ucmesl_cli.sim.batch"),
    ("from ucmesl_cli import seeds", "ucmesl_cli.seeds"),
    ("from ucmesl_cli.seeds import X", "ucmesl_cli.seeds"),
    ("import ucmesl_cli.sim.batch as b", "ucmesl_cli.sim.batch"),
    ("from ..sim.batch import BatchSim", "ucmesl_cli.sim.batch"),
    ("from . import batch", "ucmesl_cli.sim.batch"),
    ("def f():\n    from ucmesl_cli.sim.batch import BatchSim", "ucmesl_cli.sim.batch"),
    ("import importlib\nm = importlib.import_module('ucmesl_cli.sim.batch')",
     "ucmesl_cli.sim.batch"),
    ("REGISTRY = {'k': 'ucmesl_cli.sim.batch:BatchSim'}", "ucmesl_cli.sim.batch"),
])
def test_a_use_is_found_in_every_form(source, expected):
    visitor = _Uses("ucmesl_cli.sim.lidar", False, set())
    visitor.visit(ast.parse(source))
    assert expected in {u.target for u in visitor.uses}


def test_annotation_only_imports_and_docstrings_are_not_uses():
    source = ('"""See ucmesl_cli.cli.main."""\n'
              "from typing import TYPE_CHECKING\n"
              "if TYPE_CHECKING:\n    from ucmesl_cli.cli.main import app\n")
    tree = ast.parse(source)
    visitor = _Uses("ucmesl_cli.sim.lidar", False, _docstrings(tree))
    visitor.visit(tree)
    assert not visitor.uses


def test_an_upward_use_and_a_cycle_are_reported():
    up = Use("ucmesl_cli.sim.lidar", "ucmesl_cli.cli.main", 7, "import ucmesl_cli.cli.main")
    assert upward_uses([up]) == [
        "ucmesl_cli/sim/lidar.py:7: ucmesl_cli.sim.lidar (sim) uses ucmesl_cli.cli.main (cli): "
        "import ucmesl_cli.cli.main"]
    loop = [Use("ucmesl_cli.sim.lidar", "ucmesl_cli.sim.raster", 3, "x"),
            Use("ucmesl_cli.sim.raster", "ucmesl_cli.sim.lidar", 9, "y")]
    (line,) = cycles(loop)
    assert "ucmesl_cli.sim.lidar, ucmesl_cli.sim.raster" in line and "raster.py:9" in line
