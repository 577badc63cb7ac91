"""One episode as an animation (GIF, or MP4 through ffmpeg): ground truth and robot, the
belief, the g_t gauges.

Frames sample the recorded trace evenly. Left: the true world, the true path so far and
the robot; middle: the estimated path so far over the final occupancy belief (the trace
keeps poses per step, not maps); right: g_t as gauges. Under them a progress bar of mission
time, and in the title the running skill's cell when a switching controller ran.

A ``.gif`` is written by Pillow (always installed). An ``.mp4`` (H.264, yuv420p) needs
matplotlib's ffmpeg writer, i.e. an ``ffmpeg`` binary on ``PATH``; without one
:func:`mp4_unavailable` says so and :func:`render_animation` refuses in one line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import G_NAMES
from ucmesl_cli.mission.episode import EpisodeResults
from ucmesl_cli.plots import atomic_write
from ucmesl_cli.sim.draw import draw_world
from ucmesl_cli.sim.world import World

ANIMATION_SUFFIXES = (".gif", ".mp4")


def mp4_unavailable() -> str | None:
    """Why an MP4 cannot be written on this machine (None: it can)."""
    if FFMpegWriter.isAvailable():
        return None
    return ("MP4 needs matplotlib's ffmpeg writer, and no `ffmpeg` binary is on PATH; "
            "install ffmpeg, or write a .gif instead")


def _writer(path: Path, fps: int):
    if path.suffix.lower() == ".mp4":
        problem = mp4_unavailable()
        if problem:
            raise UcmeslError(f"cannot write {path}: {problem}")
        return FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
    return PillowWriter(fps=fps)


def render_animation(world: World, result: EpisodeResults, path: str | Path, *, b: int = 0,
                     frames: int = 60, fps: int = 10, skill_trace: dict | None = None,
                     dpi: int = 80, title: str = "") -> Path:
    """Write episode ``b`` of a recorded result as an animation of ``frames`` frames: a GIF,
    or an MP4 when ``path`` ends in ``.mp4`` (needs ``ffmpeg`` on PATH).

    Args:
        skill_trace: a :meth:`SwitchingController.trace` (``t``, ``cell``), or None.
    """
    if result.trace is None or result.robot is None:
        raise ValueError("render_animation needs a result recorded with record=True")
    tr = result.trace
    t = np.asarray(tr["t"])[:, b]
    steps = int(np.count_nonzero(~np.asarray(tr["done"])[:, b])) + 1
    steps = max(1, min(steps, len(t)))
    idx = np.unique(np.linspace(0, steps - 1, max(2, frames)).round().astype(int))
    true, est = np.asarray(tr["true_pose"])[:, b], np.asarray(tr["est_pose"])[:, b]
    g = np.asarray(tr["g"])[:, b]
    cells = None
    if skill_trace is not None and "cell" in skill_trace:
        cells = np.asarray(skill_trace["cell"])[:, b]

    fig = Figure(figsize=(13, 5.4), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplot_mosaic([["truth", "belief", "gauges"], ["bar", "bar", "bar"]],
                              height_ratios=[12, 1], width_ratios=[1, 1, 0.8])
    draw_world(axes["truth"], world, legend=False)
    axes["truth"].set_title("ground truth", fontsize=10)
    occ = result.robot.occ.probability()[b]
    w, h = world.size
    res = result.robot.occ.res
    ny, nx = int(np.ceil(h / res)), int(np.ceil(w / res))
    axes["belief"].imshow(occ[:ny, :nx], origin="lower", extent=(0, nx * res, 0, ny * res),
                          cmap="Greys", vmin=0, vmax=1, alpha=0.5, interpolation="nearest")
    axes["belief"].set_xlim(0, w)
    axes["belief"].set_ylim(0, h)
    axes["belief"].set_aspect("equal")
    axes["belief"].set_title("estimated path over the final belief", fontsize=10)
    true_line, = axes["truth"].plot([], [], color="black", lw=1.4, zorder=10)
    robot, = axes["truth"].plot([], [], marker="o", ms=9, color="tab:red", mec="white",
                                zorder=11)
    est_line, = axes["belief"].plot([], [], color="tab:cyan", lw=1.4, zorder=10)
    est_robot, = axes["belief"].plot([], [], marker="o", ms=9, color="tab:cyan", mec="black",
                                     zorder=11)
    gauges = axes["gauges"].barh(np.arange(len(G_NAMES)), np.zeros(len(G_NAMES)),
                                 color="teal")
    axes["gauges"].set_yticks(np.arange(len(G_NAMES)), G_NAMES, fontsize=8)
    axes["gauges"].set_xlim(0, 1)
    axes["gauges"].invert_yaxis()
    axes["gauges"].set_title("mission state g_t", fontsize=10)
    total = float(t[steps - 1]) if steps else 1.0
    progress = axes["bar"].barh([0], [0.0], color="tab:blue")[0]
    axes["bar"].set_xlim(0, max(total, 1e-9))
    axes["bar"].set_yticks([])
    axes["bar"].set_xlabel("mission time [s]")
    head = fig.suptitle("", fontsize=11)

    def draw(k: int):
        i = int(idx[k])
        true_line.set_data(true[: i + 1, 0], true[: i + 1, 1])
        robot.set_data([true[i, 0]], [true[i, 1]])
        est_line.set_data(est[: i + 1, 0], est[: i + 1, 1])
        est_robot.set_data([est[i, 0]], [est[i, 1]])
        for bar, v in zip(gauges, g[i], strict=True):
            bar.set_width(float(np.clip(v, 0, 1)))
        progress.set_width(float(t[i]))
        skill = "" if cells is None or i >= len(cells) else f", skill cell {tuple(int(c) for c in cells[i])}"
        head.set_text(f"{title + ': ' if title else ''}t = {t[i]:.1f} s{skill}")
        return [true_line, robot, est_line, est_robot, *gauges, progress, head]

    writer = _writer(Path(path), fps)
    anim = FuncAnimation(fig, draw, frames=len(idx), blit=False)
    return atomic_write(path, lambda tmp: anim.save(tmp, writer=writer, dpi=dpi))
