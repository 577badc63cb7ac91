"""ucmesl_cli.plots: matplotlib figures (Agg canvas, no pyplot state)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from matplotlib.figure import Figure

DPI = 200
"""Resolution of raster figures (PNG); PDF and SVG are vector and ignore it."""
FIGURE_SUFFIXES = (".png", ".pdf", ".svg")
"""Output formats of the figures, picked by the file's suffix."""


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: int, **kwargs) -> Path:
    """Save ``fig`` to ``path`` atomically: a temporary file in the same folder, renamed."""
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix, dir=directory)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, **kwargs)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target
