"""Shared fixtures, and the groups the tests run in under pytest-xdist."""

from __future__ import annotations

from ucmesl_cli.machine import pin_kernels, quiet_threads

pin_kernels()  # as the ``ucmesl`` command does, before anything loads numpy
quiet_threads()

import pytest  # noqa: E402

from ucmesl_cli.config import Config, load_config  # noqa: E402

SERIAL_GROUPS: dict[str, tuple[str, ...]] = {
    # Local Ray instances: a raylet, a GCS and workers each, on this machine's ports and
    # Ray's shared temporary directory.
    "ray": (
        "tests/qd/test_map_elites.py::test_real_evaluation_is_backend_independent",
        "tests/parallel/test_ray_local.py",
        "tests/parallel/test_ray_cluster.py",
    ),
    # Runs killed with SIGKILL whose left-over processes are counted, worker processes and
    # their collections, and empty numba caches compiled from scratch.
    "processes": (
        "tests/parallel/test_process_workers.py",
        "tests/parallel/test_worker_collection.py",
        "tests/test_jit_cache.py",
    ),
}
"""Tests that must not run beside each other: each group runs on one xdist worker, one test
after another (``--dist loadgroup`` in pyproject.toml). A node id prefix names a test, a
file or a directory."""


def _serial_group(nodeid: str) -> str | None:
    for group, prefixes in SERIAL_GROUPS.items():
        if any(nodeid == p or nodeid.startswith(p + "::") or nodeid.startswith(p + "[")
               or nodeid.startswith(p.rstrip("/") + "/") for p in prefixes):
            return group
    return None


def _shares_fixtures(item: pytest.Item) -> bool:
    """Whether the test uses a fixture kept for its module (or class, or package): the
    module's tests then run on one worker, so that the fixture is built once."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(d.scope in ("module", "class", "package")
               for defs in info.name2fixturedefs.values() for d in defs)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        group = _serial_group(item.nodeid)
        if group is None and _shares_fixtures(item):
            group = item.nodeid.split("::", 1)[0]
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture(scope="session")
def smoke_cfg() -> Config:
    """The smoke preset, resolved."""
    return load_config("smoke")


@pytest.fixture(scope="session")
def paper_cfg() -> Config:
    """The paper preset, resolved."""
    return load_config("paper")
