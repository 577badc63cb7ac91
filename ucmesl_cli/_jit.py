"""numba's ``njit`` and ``prange`` for the package's kernels, with a cache rule of its own.

numba keys a cached kernel on its own source file. A kernel that calls a compiled helper of
another module compiles that helper into itself, so after an edit of the helper alone the
cache would hand back the kernel built from the old helper (a development checkout meets
this after ``git pull``; an installed package rewrites every file on upgrade). The
package's kernels are therefore keyed on their own file and on the modules of
:data:`HELPER_MODULES` together: an edit of one of those recompiles every kernel, an edit of
any other file only its own. ``tests/test_jit_cache.py`` checks that the list holds every
module whose compiled functions another module's kernels call.

Every module of the package that compiles takes ``njit`` (and ``prange``) from here, so the
rule is in place before its first kernel is defined. Functions outside the package are
cached as numba always does.
"""

from __future__ import annotations

import functools
import hashlib
import os

from numba import njit, prange
from numba.core import caching

__all__ = ["HELPER_MODULES", "helper_stamp", "kernels_cached", "njit", "prange"]

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))

HELPER_MODULES = ("numerics.py", "streams.py", "sim/raster.py", "estimation/entropy.py")
"""Package modules (relative paths) whose compiled functions other modules' kernels call."""


@functools.cache
def _file_hash(path: str, mtime: float, size: int) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def helper_stamp(modules: tuple[str, ...] = HELPER_MODULES) -> tuple[str, ...]:
    """The content hashes of ``modules`` (relative to the package), in order."""
    out = []
    for rel in modules:
        path = os.path.join(PACKAGE_DIR, rel)
        st = os.stat(path)
        out.append(_file_hash(path, st.st_mtime, st.st_size))
    return tuple(out)


def _in_package(py_file: str) -> bool:
    try:
        return os.path.commonpath([os.path.abspath(py_file), PACKAGE_DIR]) == PACKAGE_DIR
    except ValueError:  # another drive
        return False


class _PackageStamp:
    """Locator mixin: a package kernel's stamp is its file's and the helper modules'."""

    @classmethod
    def from_function(cls, py_func, py_file):  # noqa: ANN001, ANN206 (numba's signature)
        if not _in_package(py_file):
            return None
        return super().from_function(py_func, py_file)

    def get_source_stamp(self):  # noqa: ANN201
        return (super().get_source_stamp(), helper_stamp())


class PackageUserProvidedLocator(_PackageStamp, caching.UserProvidedCacheLocator):
    """``NUMBA_CACHE_DIR``, for the package's kernels."""


class PackageInTreeLocator(_PackageStamp, caching.InTreeCacheLocator):
    """The source tree's ``__pycache__``, for the package's kernels."""


class PackageUserWideLocator(_PackageStamp, caching.UserWideCacheLocator):
    """The user-wide cache directory (a read-only install), for the package's kernels."""


PROBE_MODULE = "sim/batch.py"
"""The module whose cached kernels stand for the package's: every simulating command compiles
the simulator's kernels first."""


def _probe() -> None:  # pragma: no cover - only its code object is read
    pass


def kernels_cached(module: str = PROBE_MODULE) -> bool:
    """Whether the numba cache numba would use for ``module`` holds any of its kernels.

    False on a first run (a fresh install, an empty ``NUMBA_CACHE_DIR``), when every kernel
    is compiled before any work. One directory listing; whether the cached kernels are still
    current (numba checks the source stamps when it loads them) is not looked at.
    """
    py_file = os.path.join(PACKAGE_DIR, module)
    stem = os.path.splitext(os.path.basename(py_file))[0] + "."
    for cls in (PackageUserProvidedLocator, PackageInTreeLocator, PackageUserWideLocator):
        locator = cls.from_function(_probe, py_file)
        if locator is None:
            continue
        try:
            names = os.listdir(locator.get_cache_path())
        except OSError:
            return False
        return any(n.startswith(stem) and n.endswith(".nbi") for n in names)
    return False


def _install() -> None:
    classes = caching.CacheImpl._locator_classes
    ours = [PackageUserProvidedLocator, PackageInTreeLocator, PackageUserWideLocator]
    if ours[0] not in classes:
        classes[:0] = ours


_install()
