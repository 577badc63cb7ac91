"""The config package as a whole: every field documented, every name exported."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import pkgutil

import ucmesl_cli.config as package


def _modules():
    return [importlib.import_module(f"{package.__name__}.{m.name}")
            for m in pkgutil.iter_modules(package.__path__)]


def test_every_field_has_a_docstring():
    """Each field of every config dataclass is followed by a one-line docstring."""
    undocumented = []
    classes = 0
    for module in _modules():
        tree = ast.parse(inspect.getsource(module))
        for cls in (n for n in tree.body if isinstance(n, ast.ClassDef)):
            classes += 1
            body = cls.body
            for i, node in enumerate(body):
                if isinstance(node, ast.AnnAssign) and cls.name != "Config":
                    nxt = body[i + 1] if i + 1 < len(body) else None
                    if not (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                            and isinstance(nxt.value.value, str)):
                        undocumented.append(f"{cls.name}.{node.target.id}")
    assert classes >= 26  # ConfigError and the 25 dataclasses
    assert undocumented == []


def test_every_public_class_and_function_is_exported():
    """``ucmesl_cli.config`` exports each config class and function of its modules, and
    nothing that is not there."""
    defined = {
        name for module in _modules() for name, obj in vars(module).items()
        if not name.startswith("_") and (inspect.isclass(obj) or inspect.isfunction(obj))
        and obj.__module__ == module.__name__}
    assert defined <= set(package.__all__)
    assert all(hasattr(package, name) for name in package.__all__)
    assert len(set(package.__all__)) == len(package.__all__)
    assert all(dataclasses.is_dataclass(getattr(package, n)) for n in package.__all__
               if n.endswith("Config"))
