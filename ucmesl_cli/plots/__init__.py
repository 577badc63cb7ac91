"""ucmesl_cli.plots: matplotlib figures (Agg canvas, no pyplot state)."""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

from matplotlib.figure import Figure

DPI = 200
"""Resolution of raster figures (PNG); PDF and SVG are vector and ignore it."""
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
"""Output formats of the figures, picked by the file's suffix."""


def atomic_write(path: str | os.PathLike, write) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it into place, so
    that a crash never leaves a half-written figure; the temporary file goes on failure.

    The write holds the figure's lock (``storage/lock.py``), under which the temporary files
    of the same figure that a killed writer left (``.<stem>.<8 characters><suffix>``) are
    removed first."""
    from ucmesl_cli.storage.lock import output_lock

    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    with output_lock(target):
        stale = re.compile(rf"\.{re.escape(target.stem)}\.[A-Za-z0-9_]{{8}}"
                           rf"{re.escape(target.suffix)}")
        for name in os.listdir(directory):
            if stale.fullmatch(name):
                (directory / name).unlink(missing_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix,
                                   dir=directory)
        os.close(fd)
        try:
            write(tmp)
            os.chmod(tmp, 0o644)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return target


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: int, **kwargs) -> Path:
    """Save ``fig`` to ``path`` atomically (:func:`atomic_write`)."""
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, **kwargs))
