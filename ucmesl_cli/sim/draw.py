"""A generated world drawn on a matplotlib ``Axes``: obstacles, victims, distractors, hazards.

:func:`draw_world` is what every picture of a world starts from: ``ucmesl render world``
(``plots/world.py``), the episode pictures and animations, and the environments' render mode
(``mission/render.py``). It draws on the axes it is given, so nothing touches pyplot's global
figure registry and it runs headless. matplotlib is imported by whoever imports this module.
"""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from ucmesl_cli.sim.frame import MOD_ACOUSTIC, MOD_CO2, MOD_THERMAL, MOD_VISUAL
from ucmesl_cli.sim.generate import swept_polygons
from ucmesl_cli.sim.world import (
    BLOCKED_DOOR,
    DEBRIS,
    RUBBLE,
    WALL,
    World,
    dynamic_pose,
    oriented_box,
    transform,
)

_KIND_STYLE = {
    WALL: ("#4a4a4a", "wall / rock"),
    RUBBLE: ("#8c6d46", "rubble pile"),
    DEBRIS: ("#d19a5b", "roof debris"),
    BLOCKED_DOOR: ("#c0392b", "blocked doorway"),
}
_VICTIM = "#e0119d"
_PLUME = "#7d3c98"
_DYNAMIC = "#1f77b4"
_DISTRACTOR_STYLE = {
    MOD_THERMAL: ("o", "warm debris (thermal distractor)"),
    MOD_ACOUSTIC: ("^", "settling rubble (acoustic distractor)"),
    MOD_VISUAL: ("D", "human-shaped clutter (visual distractor)"),
    MOD_CO2: ("v", "decaying matter (CO2 distractor)"),
}
"""Marker and legend label of each modality's distractors (``World.distractors``)."""
_DISTRACTOR = "#17becf"


def _grid(ax: Axes, world: World, values: np.ndarray, cmap: str, vmax: float, alpha: float,
          floor: float):
    """Draw a ``water_res`` grid, transparent where it is below ``floor``."""
    ny, nx = values.shape
    extent = (0.0, nx * world.water_res, 0.0, ny * world.water_res)
    masked = np.ma.masked_less_equal(values, floor)
    if masked.count() == 0:
        return None
    return ax.imshow(masked, origin="lower", extent=extent, cmap=cmap, vmin=0.0, vmax=vmax,
                     alpha=alpha, interpolation="nearest", zorder=0)


def draw_world(ax: Axes, world: World, *, legend: bool = True) -> None:
    """Draw ``world`` into ``ax``: ground truth layers, obstacles, hazards, victims, start.

    Args:
        ax: a matplotlib axes (its figure gets a water-depth colour bar in flood worlds).
        world: the world to draw.
        legend: whether to add a legend of the elements present.
    """
    w, h = world.size
    handles: list = []

    water = _grid(ax, world, world.water_depth, "Blues", max(0.3, float(world.water_depth.max())),
                  0.85, 0.0)
    if water is not None:
        cax = ax.inset_axes((1.01, 0.0, 0.03 * min(1.0, h / w), 1.0))
        ax.figure.colorbar(water, cax=cax, label="water depth [m]")
        handles.append(Patch(facecolor="#6baed6", label="water"))
    if _grid(ax, world, 1.0 - world.terrain, "Oranges", 0.7, 0.5, 0.02) is not None:
        handles.append(Patch(facecolor="#fdae6b", label="terrain slowdown / roof collapse"))
    if _grid(ax, world, world.smoke, "Greys", 1.5, 0.45, 0.05) is not None:
        handles.append(Patch(facecolor="#bdbdbd", label="smoke / dust"))

    for x, y, r, c in world.heat_pockets:
        ax.add_patch(Circle((x, y), r, facecolor="red", alpha=0.1 + 0.3 * c, edgecolor="red",
                            zorder=1))
    if len(world.heat_pockets):
        handles.append(Patch(facecolor="red", alpha=0.35, label="heat pocket"))
    for x, y, r, _ in world.unstable_zones:
        ax.add_patch(Circle((x, y), r, facecolor="none", edgecolor="#b7950b", hatch="///",
                            linewidth=1.2, zorder=1))
    if len(world.unstable_zones):
        handles.append(Patch(facecolor="none", edgecolor="#b7950b", hatch="///",
                             label="unstable zone"))

    kinds = np.asarray(world.obstacle_kind)
    for kind, (color, label) in _KIND_STYLE.items():
        polys = [p for p, k in zip(world.obstacles, kinds, strict=True) if k == kind]
        if polys:
            ax.add_collection(PolyCollection(polys, facecolors=color, edgecolors=color,
                                             linewidths=0.5, zorder=3))
            handles.append(Patch(facecolor=color, label=label))
    shiny = [p for p, r in zip(world.obstacles, world.obstacle_reflective, strict=True) if r]
    if shiny:
        ax.add_collection(PolyCollection(shiny, facecolors="none", edgecolors="#00e5ff",
                                         linewidths=1.6, zorder=4))
        handles.append(Patch(facecolor="#4a4a4a", edgecolor="#00e5ff", label="reflective"))

    doors = world.doorways
    for blocked, marker, color, label in ((0.0, "s", "#2ecc71", "doorway"),
                                          (1.0, "X", "#c0392b", "doorway (blocked)")):
        sel = doors[doors[:, 3] == blocked] if len(doors) else doors
        if len(sel):
            ax.scatter(sel[:, 0], sel[:, 1], marker=marker, s=30, c=color, edgecolors="black",
                       linewidths=0.5, zorder=5)
            handles.append(Line2D([], [], marker=marker, color="none", markerfacecolor=color,
                                  markeredgecolor="black", label=label))
    if len(world.landmarks):
        ax.scatter(world.landmarks[:, 0], world.landmarks[:, 1], marker="+", s=18, c="black",
                   linewidths=0.7, alpha=0.6, zorder=5)
        handles.append(Line2D([], [], marker="+", color="none", markeredgecolor="black",
                              label="landmark"))

    for obs, swept in zip(world.dynamic, swept_polygons(world.dynamic), strict=True):
        ax.add_patch(Polygon(swept, closed=True, facecolor=_DYNAMIC, alpha=0.15,
                             edgecolor="none", zorder=2))
        at0 = transform(obs.vertices, dynamic_pose(obs, 0.0))
        ax.add_patch(Polygon(at0, closed=True, fill=False, edgecolor=_DYNAMIC, linestyle="--",
                             linewidth=1.4, zorder=6))
    if world.dynamic:
        handles.append(Patch(facecolor=_DYNAMIC, alpha=0.3, edgecolor=_DYNAMIC, linestyle="--",
                             label="dynamic obstacle (t=0, swept)"))

    if len(world.plumes):
        ax.scatter(world.plumes[:, 0], world.plumes[:, 1], marker="P", s=60 + 80 * world.plumes[:, 2],
                   c=_PLUME, edgecolors="white", linewidths=0.6, zorder=7)
        handles.append(Line2D([], [], marker="P", color="none", markerfacecolor=_PLUME,
                              label="toxic plume source"))
    dis = np.asarray(world.distractors).reshape(-1, 3)
    for modality, (marker, label) in _DISTRACTOR_STYLE.items():
        sel = dis[dis[:, 2].astype(np.int64) == modality]
        if len(sel):
            ax.scatter(sel[:, 0], sel[:, 1], marker=marker, s=45, c=_DISTRACTOR,
                       edgecolors="black", linewidths=0.6, zorder=8)
            handles.append(Line2D([], [], marker=marker, color="none",
                                  markerfacecolor=_DISTRACTOR, markeredgecolor="black",
                                  label=label))
    if world.n_victims:
        ax.scatter(world.victims[:, 0], world.victims[:, 1], marker="*", s=220, c=_VICTIM,
                   edgecolors="black", linewidths=0.8, zorder=9)
        handles.append(Line2D([], [], marker="*", color="none", markerfacecolor=_VICTIM,
                              markeredgecolor="black", markersize=12, label="victim"))

    x, y, th = world.start_pose
    ax.add_patch(Polygon(oriented_box(x, y, 0.6, 0.4, th), closed=True, facecolor="#f1c40f",
                         edgecolor="black", linewidth=0.8, zorder=8))
    ax.arrow(x, y, 0.9 * np.cos(th), 0.9 * np.sin(th), width=0.06, head_width=0.3,
             length_includes_head=True, color="black", zorder=9)
    handles.append(Line2D([], [], marker=">", color="black", markerfacecolor="#f1c40f",
                          label="start pose"))

    ax.set_xlim(0.0, w)
    ax.set_ylim(0.0, h)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    n_blocked = int(doors[:, 3].sum()) if len(doors) else 0
    n_haz = len(world.heat_pockets) + len(world.unstable_zones) + len(world.plumes)
    ax.set_title(f"{world.family} seed {world.seed}: {len(world.rooms)} "
                 f"{'tunnel boxes' if world.family == 'flood' else 'rooms'}, "
                 f"{world.n_victims} victims, {len(doors)} doorways ({n_blocked} blocked), "
                 f"{n_haz} hazards, {len(world.dynamic)} dynamic", fontsize=10)
    if legend:
        if w / h > 2.0:
            ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.3),
                      ncol=min(6, len(handles)), fontsize=8, frameon=False)
        else:
            ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8,
                      frameon=False)
