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
from ucmesl_cli.mission.episode import EpisodeResults
from ucmesl_cli.plots import save_figure
from ucmesl_cli.sim.draw import draw_world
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


END_REASONS = ("running", "time up", "collisions", "stuck", "hazard budget", "battery")
"""``termination`` codes of the episode metrics (``sim.batch.REASON_NAMES``), in words."""


def episode_title(world: World, result: EpisodeResults, b: int = 0, *, level: str = "",
                  policy: str = "") -> str:
    """One line: family, seed, level, policy; victims, TTFV, coverage, collisions, Q and why
    the episode ended."""
    m = {k: float(np.asarray(v)[b]) for k, v in result.metrics.items()}
    code = int(m.get("termination", 0))
    reason = END_REASONS[code] if 0 <= code < len(END_REASONS) else f"code {code}"
    ttfv = m.get("ttfv", float("nan"))
    head = ", ".join(x for x in (f"{world.family} seed {world.seed}",
                                 f"degradation {level}" if level else "", policy) if x)
    return (f"{head}: victims {m['victims']:.0f}/{world.n_victims}, TTFV "
            f"{'none' if not np.isfinite(ttfv) else f'{ttfv:.1f} s'}, coverage "
            f"{m['S_coverage']:.2f}, collisions {m['collisions']:.0f}, Q {m['Q']:.2f}; "
            f"ended: {reason}")


def render_episode(world: World, result: EpisodeResults, path: str | Path, *, b: int = 0,
                   dpi: int = 200, level: str = "", policy: str = "") -> Path:
    """Draw episode ``b`` of a recorded :func:`run_episodes` result into ``path``.

    ``level`` and ``policy`` (e.g. ``"skill at cell (3, 4, 1)"``) go into the title."""
    if result.trace is None or result.robot is None:
        raise ValueError("render_episode needs a result recorded with record=True")
    trace, robot = result.trace, result.robot
    fig = Figure(figsize=(17, 6.6), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplot_mosaic([["truth", "occ", "haz", "vic"], ["sig", "sig", "sig", "sig"]],
                              height_ratios=[2.4, 1])
    draw_world(axes["truth"], world, legend=False)
    _paths(axes["truth"], trace, b)
    axes["truth"].legend(loc="upper right", fontsize=7)
    axes["truth"].set_title("ground truth", fontsize=10)

    occ = robot.occ.probability()[b]
    im = _grid(axes["occ"], occ, world, robot.occ.res, "Greys", "occupancy belief p(occ)")
    _paths(axes["occ"], trace, b)
    fig.colorbar(im, ax=axes["occ"], shrink=0.7)
    haz = robot.hazmap.composite()[b]
    # The map's own range: a room with one weak source would otherwise be all black.
    top = float(np.nanmax(haz)) if np.isfinite(haz).any() else 0.0
    im = _grid(axes["haz"], haz, world, robot.hazmap.res, "YlOrRd",
               f"hazard map H_haz (max {top:.2f})", vmax=top if top > 0.01 else 1.0)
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
    fig.suptitle(episode_title(world, result, b, level=level, policy=policy), fontsize=12)
    return save_figure(fig, path, dpi=dpi)
