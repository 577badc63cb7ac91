"""The ``rgb_array`` render mode of both environments: one running episode as an RGB frame.

Left: the true world (:func:`ucmesl_cli.sim.draw.draw_world`), the true path so far and
the robot; right: g_t as gauges (as ``render episode -o ep.gif`` draws them). The title gives
the family, world seed, mission time and, in ``SkillSelect``, the running elite's cell.

The world is drawn once per episode; each frame moves the path, the robot and the gauges and
redraws the Agg canvas. Every frame of an environment has the same size (``FRAME_SIZE``), as
video recorders expect. matplotlib is imported only when an environment is made with
``render_mode="rgb_array"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

RENDER_MODES = ["rgb_array"]
RENDER_FPS = 10
"""Frames per second of mission time the frames are meant to be played at (10 Hz control)."""
FIGSIZE = (8.0, 4.0)
DPI = 80
FRAME_SIZE = (int(FIGSIZE[1] * DPI), int(FIGSIZE[0] * DPI))
"""(H, W) of every frame."""
ROBOT_COLOUR = "#d62728"
"""The robot's marker."""


def check_render_mode(render_mode: str | None, name: str) -> None:
    """Refuse a render mode other than None and ``rgb_array``."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"{name} renders only {RENDER_MODES} (or None), not {render_mode!r}")


class EpisodeFrames:
    """Frames of slot 0 of a running :class:`~ucmesl_cli.mission.mission.Mission`.

    Call :meth:`start` after every reset and :meth:`note` after every step (both only record
    the true pose), :meth:`frame` to draw.
    """

    def __init__(self) -> None:
        self._world: Any = None
        self._path: list[np.ndarray] = []
        self._fig: Any = None
        self._artists: dict[str, Any] = {}

    def start(self, mission: Any) -> None:
        """A new episode of ``mission``'s slot 0 (its world is drawn at the next frame)."""
        self._world = None
        self._path = []
        self.note(mission)

    def note(self, mission: Any) -> None:
        """Record slot 0's true pose after a reset or step."""
        self._path.append(np.asarray(mission.frame.true_pose[0, :2], dtype=np.float64).copy())

    def _build(self, world: Any) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from ucmesl_cli.layout import G_NAMES
        from ucmesl_cli.sim.draw import draw_world

        fig = Figure(figsize=FIGSIZE, dpi=DPI)
        FigureCanvasAgg(fig)
        ax_world = fig.add_axes((0.07, 0.1, 0.5, 0.78))
        ax_g = fig.add_axes((0.8, 0.1, 0.17, 0.78))
        draw_world(ax_world, world, legend=False)
        ax_world.set_title("")
        ax_world.tick_params(labelsize=7)
        ax_world.xaxis.label.set_size(8)
        ax_world.yaxis.label.set_size(8)
        path, = ax_world.plot([], [], color="black", lw=1.4, zorder=10)
        robot, = ax_world.plot([], [], marker="o", ms=8, color=ROBOT_COLOUR, mec="white",
                               zorder=11)
        gauges = ax_g.barh(np.arange(len(G_NAMES)), np.zeros(len(G_NAMES)), color="teal")
        ax_g.set_yticks(np.arange(len(G_NAMES)), G_NAMES, fontsize=7)
        ax_g.set_xlim(0.0, 1.0)
        ax_g.invert_yaxis()
        ax_g.tick_params(axis="x", labelsize=7)
        ax_g.set_title("g_t", fontsize=9)
        head = fig.suptitle("", fontsize=9)
        self._fig = fig
        self._artists = {"path": path, "robot": robot, "gauges": gauges, "head": head}
        self._world = world

    def frame(self, mission: Any, *, skill: str = "") -> np.ndarray:
        """The current (H, W, 3) uint8 frame of slot 0 (``skill``: text for the title)."""
        world = mission.worlds[0]
        if self._world is not world:
            self._build(world)
        a = self._artists
        path = np.array(self._path) if self._path else np.zeros((0, 2))
        a["path"].set_data(path[:, 0], path[:, 1])
        pose = mission.frame.true_pose[0]
        a["robot"].set_data([float(pose[0])], [float(pose[1])])
        for bar, v in zip(a["gauges"], np.asarray(mission.g[0], dtype=np.float64), strict=True):
            bar.set_width(float(np.clip(v, 0.0, 1.0)))
        text = f"{world.family} seed {world.seed}, t = {float(mission.t[0]):.1f} s"
        a["head"].set_text(text + (f", {skill}" if skill else ""))
        canvas = self._fig.canvas
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()

    def close(self) -> None:
        self._fig = None
        self._artists = {}
        self._world = None
