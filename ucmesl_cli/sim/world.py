"""Ground-truth rescue worlds: the data every generator produces and the simulator consumes.

Conventions (used throughout ``ucmesl_cli.sim``):

* World frame: metres, origin at the arena's lower-left corner, x to the right, y up; the
  arena is ``[0, W] x [0, H]``. Headings are radians counter-clockwise from +x.
* Obstacles are convex polygons with counter-clockwise vertices. The arena boundary is made
  of wall polygons too, so every world is closed.
* Grids (water depth, terrain, ground-truth free space) are row-major ``(ny, nx)`` arrays whose
  cell ``(iy, ix)`` covers ``[ix*res, (ix+1)*res) x [iy*res, (iy+1)*res)``.
* Every array is float64 unless noted; counts of things may be zero (an empty ``(0, k)`` array).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Obstacle kinds (World.obstacle_kind).
WALL = 0
RUBBLE = 1
DEBRIS = 2
BLOCKED_DOOR = 3
OBSTACLE_KIND_NAMES = ("wall", "rubble", "debris", "blocked_door")

# Dynamic obstacle kinds (DynamicObstacle.kind).
DYN_DOOR = 0
DYN_DEBRIS = 1


@dataclass
class DynamicObstacle:
    """A moving convex polygon (urban: swinging doors, settling debris).

    The pose at time ``t`` is given by :func:`dynamic_pose`; ``vertices`` are in the
    obstacle's local frame (the hinge for a door, the centroid for debris).
    """

    kind: int
    """DYN_DOOR or DYN_DEBRIS."""
    vertices: np.ndarray
    """(n, 2) convex polygon in the local frame, counter-clockwise."""
    anchor: np.ndarray
    """(3,) world pose (x, y, theta) of the local frame at rest."""
    amplitude: float
    """Door: swing amplitude in rad. Debris: slide distance in m."""
    period: float
    """Door: swing period in s. Debris: duration of the slide in s."""
    phase: float
    """Door: phase in rad. Debris: start time of the slide in s."""
    direction: float = 0.0
    """Debris: slide direction in rad (world frame)."""


def dynamic_poses(is_door: np.ndarray, anchor: np.ndarray, amplitude: np.ndarray,
                  period: np.ndarray, phase: np.ndarray, direction: np.ndarray,
                  t: float) -> np.ndarray:
    """World poses (K, 3) of K dynamic obstacles at time ``t``, from their (K,) parameters.

    A door swings intermittently (it rests shut half of each period); debris slides
    ``amplitude`` metres along ``direction`` during ``[phase, phase + period]``.
    """
    swing = amplitude * np.maximum(np.sin(2.0 * np.pi * t / period + phase), 0.0)
    slide = amplitude * np.clip((t - phase) / period, 0.0, 1.0)
    out = np.array(anchor, dtype=np.float64, copy=True).reshape(-1, 3)
    out[:, 2] += np.where(is_door, swing, 0.0)
    out[:, 0] += np.where(is_door, 0.0, slide * np.cos(direction))
    out[:, 1] += np.where(is_door, 0.0, slide * np.sin(direction))
    return out


def dynamic_pose(obs: DynamicObstacle, t: float) -> np.ndarray:
    """World pose (x, y, theta) of one dynamic obstacle at time ``t`` in s."""
    return dynamic_poses(np.array([obs.kind == DYN_DOOR]), obs.anchor, np.array([obs.amplitude]),
                         np.array([obs.period]), np.array([obs.phase]),
                         np.array([obs.direction]), t)[0]


@dataclass
class World:
    """One procedurally generated scenario: the ground truth of Sec. 3.1's state s_t."""

    family: str
    """"rubble", "flood" or "urban"."""
    seed: int
    """Seed the generator was called with."""
    size: tuple[float, float]
    """(W, H) arena size in m."""
    obstacles: list[np.ndarray]
    """Static convex polygons, each (n, 2), counter-clockwise; includes the boundary walls."""
    obstacle_kind: np.ndarray
    """(n_obstacles,) int: WALL, RUBBLE, DEBRIS or BLOCKED_DOOR."""
    obstacle_reflective: np.ndarray
    """(n_obstacles,) bool: reflective surfaces that cause false LiDAR returns (flood)."""
    start_pose: np.ndarray
    """(3,) x, y, theta of the robot at t = 0."""
    victims: np.ndarray
    """(V, 2) victim positions."""
    victim_signature: np.ndarray
    """(V, 3) thermal, acoustic, CO2 signature strengths in [0, 1]."""
    rooms: np.ndarray
    """(R, 4) axis-aligned room or branch boxes x0, y0, x1, y1 (for placement and plots)."""
    doorways: np.ndarray
    """(D, 4) doorway centre x, y, orientation theta, blocked (0/1)."""
    heat_pockets: np.ndarray
    """(P, 4) x, y, radius, peak intensity c_haz."""
    unstable_zones: np.ndarray
    """(U, 4) x, y, radius, intensity."""
    plumes: np.ndarray
    """(G, 4) toxic gas sources: x, y, peak concentration, release time in s."""
    water_res: float = 0.25
    """Cell size of ``water_depth`` and ``terrain`` in m."""
    water_depth: np.ndarray = field(default_factory=lambda: np.zeros((1, 1)))
    """(ny, nx) water depth in m (zeros outside flood)."""
    terrain: np.ndarray = field(default_factory=lambda: np.ones((1, 1)))
    """(ny, nx) speed factor in (0, 1] from irregular terrain and roof debris."""
    smoke: np.ndarray = field(default_factory=lambda: np.zeros((1, 1)))
    """(ny, nx) smoke/dust density in [0, 1] degrading the visual detector."""
    dynamic: list[DynamicObstacle] = field(default_factory=list)
    """Moving obstacles (urban)."""
    landmarks: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """(L, 2) distinctive features (doorway jambs, debris corners) the SLAM front end observes."""
    free_res: float = 0.1
    """Cell size of ``free_mask`` in m (the map resolution, Sec. 4.1)."""
    free_mask: np.ndarray = field(default_factory=lambda: np.zeros((1, 1), dtype=bool))
    """(ny, nx) bool: ground-truth free cells reachable from the start (the set F, Sec. 5.2.2)."""
    distractors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(K, 3) x, y, modality (``sim.frame.MOD_*``): clutter that fools one victim detector
    (warm debris, settling rubble, human-shaped clutter, decaying matter; Sec. 4.4, 7.2)."""
    _victim_paths: tuple | None = field(default=None, repr=False, compare=False)
    _segments: tuple | None = field(default=None, repr=False, compare=False)

    def victim_paths(self) -> tuple[np.ndarray, float]:
        """(V, cy, cx) free-path distances from each victim (``sim.geodesic``), cell size.

        Computed on first use and kept with the world (worlds are reused across batches).
        """
        if self._victim_paths is None:
            from ucmesl_cli.sim.geodesic import geodesic_distance
            self._victim_paths = geodesic_distance(self.free_mask, self.free_res, self.victims)
        return self._victim_paths

    @property
    def n_victims(self) -> int:
        """Number of victims."""
        return int(self.victims.shape[0])

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """All static polygon edges.

        Computed once and kept with the world while ``obstacles`` and
        ``obstacle_reflective`` are the same objects of the same lengths (worlds are treated
        as immutable once a simulation uses them; a generator that replaces the list gets
        fresh edges). The arrays returned are read-only.

        Returns:
            seg: (S, 4) x0, y0, x1, y1.
            reflective: (S,) bool, inherited from the polygon.
        """
        key = (self.obstacles, self.obstacle_reflective, len(self.obstacles),
               len(self.obstacle_reflective))
        cached = self._segments
        if cached is not None and all(a is b for a, b in zip(cached[0][:2], key[:2],
                                                             strict=True)) \
                and cached[0][2:] == key[2:]:
            return cached[1], cached[2]
        segs, refl = [], []
        for poly, r in zip(self.obstacles, self.obstacle_reflective, strict=True):
            nxt = np.roll(poly, -1, axis=0)
            segs.append(np.hstack([poly, nxt]))
            refl.append(np.full(len(poly), bool(r)))
        if not segs:
            seg, reflective = np.zeros((0, 4)), np.zeros(0, dtype=bool)
        else:
            seg, reflective = np.vstack(segs), np.concatenate(refl)
        seg.flags.writeable = False
        reflective.flags.writeable = False
        self._segments = (key, seg, reflective)
        return seg, reflective

    def grid_value(self, grid: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Nearest-cell lookup of a ``water_res`` grid at (N, 2) points (outside -> edge)."""
        ix = np.clip((points[:, 0] / self.water_res).astype(np.int64), 0, grid.shape[1] - 1)
        iy = np.clip((points[:, 1] / self.water_res).astype(np.int64), 0, grid.shape[0] - 1)
        return grid[iy, ix]


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """Axis-aligned rectangle as a (4, 2) counter-clockwise polygon."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def oriented_box(cx: float, cy: float, length: float, width: float, theta: float) -> np.ndarray:
    """Rectangle centred at (cx, cy), ``length`` along heading ``theta``, (4, 2) CCW."""
    c, s = np.cos(theta), np.sin(theta)
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def transform(vertices: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Local (n, 2) vertices placed at world pose (x, y, theta)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    rot = np.array([[c, -s], [s, c]])
    return vertices @ rot.T + pose[:2]
