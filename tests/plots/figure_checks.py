"""Checks of a figure file: it opens, has the expected size, and is not blank."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from PIL import Image


def check_png(path: Path, *, min_width: int = 600, min_height: int = 300,
              dpi: int | None = None) -> np.ndarray:
    """Open ``path`` as a PNG and check it is not blank; returns the RGB pixels."""
    with Image.open(path) as im:
        assert im.format == "PNG"
        width, height = im.size
        if dpi is not None:
            assert round(im.info["dpi"][0]) == dpi
        rgb = np.asarray(im.convert("RGB"), dtype=np.int32)
    assert width >= min_width and height >= min_height, (width, height)
    ink = np.any(rgb < 235, axis=2).mean()  # share of pixels that are not (near) white
    assert ink > 0.02, f"{path} is (nearly) blank: {ink:.3%} ink"
    packed = (rgb[::3, ::3, 0] << 16) | (rgb[::3, ::3, 1] << 8) | rgb[::3, ::3, 2]
    assert len(np.unique(packed)) > 20, f"{path} has almost no colours"
    return rgb


def check_vector(path: Path) -> None:
    """A PDF or SVG file that starts as one and has content."""
    head = path.read_bytes()[:200]
    if path.suffix == ".pdf":
        assert head.startswith(b"%PDF")
    else:
        assert b"<svg" in path.read_bytes()[:2000] or head.startswith(b"<?xml")
    assert path.stat().st_size > 5000


def axes_with_data(fig: Figure) -> list:
    """The figure's axes that draw something (lines, images, bars or collections)."""
    return [ax for ax in fig.axes
            if ax.lines or ax.images or ax.patches or ax.collections]


class FigureRecorder:
    """Wraps a module's ``save_figure`` so a test can see the Figure it saved."""

    def __init__(self, monkeypatch, *modules) -> None:
        self.figures: list[Figure] = []
        for module in modules:
            real = module.save_figure

            def record(fig, path, *, dpi, _real=real, **kw):
                self.figures.append(fig)
                return _real(fig, path, dpi=dpi, **kw)
            monkeypatch.setattr(module, "save_figure", record)
