"""Pictures of generated worlds (``ucmesl render world``).

Built on ``matplotlib.figure.Figure`` with the Agg canvas, so nothing touches pyplot's global
figure registry and it runs headless; the world itself is drawn by
:func:`ucmesl_cli.sim.draw.draw_world`.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ucmesl_cli.plots import save_figure
from ucmesl_cli.sim.draw import draw_world
from ucmesl_cli.sim.world import World


def render_world(world: World, path: str | Path, *, dpi: int = 120) -> Path:
    """Draw ``world`` and save it to ``path`` (format from the suffix: png, pdf, svg).

    Returns:
        The path written.
    """
    path = Path(path)
    w, h = world.size
    aspect = w / h
    figsize = (14.0, 14.0 / aspect + 2.2) if aspect > 2.0 else (7.0 * aspect + 3.0, 7.0)
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    draw_world(fig.add_subplot(1, 1, 1), world)
    return save_figure(fig, path, dpi=dpi, bbox_inches="tight")
