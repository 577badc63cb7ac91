"""One episode as a picture: ground truth beside the robot's belief, and the mission state.

Panels: the true world with the true and estimated paths; the occupancy belief; the hazard
map H_haz; the victim likelihood with confirmed places; and the g_t signals over time
(global entropy, pose uncertainty, local hazard, peak victim likelihood).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ucmesl_cli.layout import G_INDEX
from ucmesl_cli.plots import save_figure
from ucmesl_cli.plots.world import draw_world
from ucmesl_cli.runtime.episode import EpisodeResults
from ucmesl_cli.sim.world import World


def _paths(ax, trace: dict[str, np.ndarray], b: int) -> None:
    true, est = trace["true_pose"][:, b], trace["est_pose"][:, b]
    ax.plot(true[:, 0], true[:, 1], color="black", lw=1.4, label="true path")
    ax.plot(est[:, 0], est[:, 1], color="tab:cyan", lw=1.2, ls="--", label="estimated path")


def _grid(ax, grid: np.ndarray, world: World, res: float, cmap: str, title: str,
          vmin: float = 0.0, vmax: float = 1.0):
    w, h = world.size
    ny, nx = int(np.ceil(h / res)), int(np.ceil(w / res))
    im = ax.imshow(grid[:ny, :nx], origin="lower", extent=(0, nx * res, 0, ny * res),
                   cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
    ax.set_xlim(0, w)
    ax.set_ylim(0, h)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)
    return im


def render_episode(world: World, result: EpisodeResults, path: str | Path, *, b: int = 0,
                   dpi: int = 110) -> Path:
    """Draw episode ``b`` of a recorded :func:`run_episodes` result into ``path``."""
    if result.trace is None or result.robot is None:
        raise ValueError("render_episode needs a result recorded with record=True")
    trace, robot = result.trace, result.robot
    fig = Figure(figsize=(16, 9), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplot_mosaic([["truth", "occ", "haz", "vic"], ["sig", "sig", "sig", "sig"]],
                              height_ratios=[2.2, 1])
    draw_world(axes["truth"], world, legend=False)
    _paths(axes["truth"], trace, b)
    axes["truth"].legend(loc="upper right", fontsize=7)
    axes["truth"].set_title("ground truth", fontsize=10)

    occ = robot.occ.probability()[b]
    im = _grid(axes["occ"], occ, world, robot.occ.res, "Greys", "occupancy belief p(occ)")
    _paths(axes["occ"], trace, b)
    fig.colorbar(im, ax=axes["occ"], shrink=0.7)
    im = _grid(axes["haz"], robot.hazmap.composite()[b], world, robot.hazmap.res, "inferno",
               "hazard map H_haz")
    fig.colorbar(im, ax=axes["haz"], shrink=0.7)
    im = _grid(axes["vic"], robot.victims.v[b], world, robot.victims.res, "viridis",
               "victim likelihood v_i")
    fig.colorbar(im, ax=axes["vic"], shrink=0.7)
    conf = [(x, y) for bb, x, y, _ in robot.confirmed if bb == b]
    if conf:
        c = np.array(conf)
        axes["vic"].scatter(c[:, 0], c[:, 1], marker="o", facecolors="none",
                            edgecolors="white", s=90, label="confirmed place")
    if world.n_victims:
        axes["vic"].scatter(world.victims[:, 0], world.victims[:, 1], marker="*", c="red",
                            s=80, label="true victim")
    axes["vic"].legend(loc="upper right", fontsize=7)

    t = trace["t"][:, b]
    g = trace["g"][:, b]
    ax = axes["sig"]
    for name, colour in (("h_global", "teal"), ("pose_trace", "tab:orange"),
                         ("hazard", "tab:red"), ("victim_max", "purple"),
                         ("comms", "tab:gray")):
        ax.plot(t, g[:, G_INDEX[name]], color=colour, label=name)
    ax.set_xlabel("mission time [s]")
    ax.set_ylabel("g_t (normalised)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="upper right", ncol=5, fontsize=8)
    m = {k: float(np.asarray(v)[b]) for k, v in result.metrics.items()}
    fig.suptitle(f"{world.family} seed {world.seed}: victims {m['victims']:.0f}/"
                 f"{world.n_victims}, coverage {m['S_coverage']:.2f}, collisions "
                 f"{m['collisions']:.0f}, Q {m['Q']:.2f}", fontsize=12)
    return save_figure(fig, path, dpi=dpi)
