"""The package's numba cache rule (``ucmesl_cli/_jit.py``): a kernel is recompiled when a
compiled helper it calls from another module changes."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import ucmesl_cli
from ucmesl_cli._jit import HELPER_MODULES

PACKAGE = Path(ucmesl_cli.__file__).parent


def _compiled_names(tree: ast.Module) -> set[str]:
    """Names of the module's functions decorated with ``njit`` (any form)."""
    out = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            for dec in node.decorator_list:
                target = dec.func if isinstance(dec, ast.Call) else dec
                name = target.attr if isinstance(target, ast.Attribute) else \
                    getattr(target, "id", "")
                if name in ("njit", "jit"):
                    out.add(node.name)
    return out


def test_helper_modules_hold_every_module_whose_kernels_others_call():
    modules = {p.relative_to(PACKAGE).as_posix(): ast.parse(p.read_text())
               for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts}
    compiled = {rel: _compiled_names(tree) for rel, tree in modules.items()}
    needed = set()
    for rel, tree in modules.items():
        imported: dict[str, str] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("ucmesl_cli."):
                src = node.module.removeprefix("ucmesl_cli.").replace(".", "/") + ".py"
                for alias in node.names:
                    if alias.name in compiled.get(src, ()):
                        imported[alias.asname or alias.name] = src
        kernels = [n for n in tree.body
                   if isinstance(n, ast.FunctionDef) and n.name in compiled[rel]]
        for kernel in kernels:
            for node in ast.walk(kernel):
                if isinstance(node, ast.Name) and node.id in imported:
                    needed.add(imported[node.id])
    assert needed, "the scan found no cross-module compiled call at all"
    assert needed <= set(HELPER_MODULES), sorted(needed - set(HELPER_MODULES))


def test_editing_a_helper_recompiles_the_kernels_that_call_it(tmp_path):
    pkg = tmp_path / "src" / "ucmesl_cli"
    shutil.copytree(PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "_probe.py").write_text(textwrap.dedent("""
        from ucmesl_cli._jit import njit
        from ucmesl_cli.numerics import clip_scalar


        @njit(cache=True)
        def probe(x):
            return clip_scalar(x, 0.0, 1.0)
        """))
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "src"),
           "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    script = ("from ucmesl_cli._probe import probe; print(probe(3.0), "
              "sum(probe.stats.cache_hits.values()))")

    def run() -> list[str]:
        out = subprocess.run([sys.executable, "-c", script], env=env, check=True,
                             capture_output=True, text=True, cwd=tmp_path)
        return out.stdout.split()

    assert run() == ["1.0", "0"]  # compiled and cached
    assert run() == ["1.0", "1"]  # loaded from the cache
    numerics = pkg / "numerics.py"
    text = numerics.read_text()
    assert text.count("        return hi\n") == 1
    numerics.write_text(text.replace("        return hi\n", "        return hi + 1.0\n"))
    assert run() == ["2.0", "0"]  # the helper changed: compiled again, not the stale kernel


def test_kernels_cached_is_false_for_an_empty_cache_and_true_once_an_index_is_there(
        tmp_path, monkeypatch, capsys):
    from numba.core import config

    from ucmesl_cli import _jit
    from ucmesl_cli.cli.common import compile_note

    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path / "numba"))
    assert not _jit.kernels_cached()
    assert compile_note()
    err = capsys.readouterr().err
    assert err.startswith("compiling kernels (first run, about") and err.count("\n") == 1
    locator = _jit.PackageUserProvidedLocator.from_function(
        _jit._probe, str(PACKAGE / _jit.PROBE_MODULE))
    cache = Path(locator.get_cache_path())
    assert cache.is_relative_to(tmp_path)
    (cache / "other._kernel-10.py311.nbi").write_bytes(b"")  # another module's kernel
    assert not _jit.kernels_cached()
    (cache / "batch._advance_kernel-528.py311.nbi").write_bytes(b"")
    assert _jit.kernels_cached()
    assert not compile_note()
    assert capsys.readouterr().err == ""
