"""Hazard field estimation: thermal, gas (kriging) and water layers, composite H_haz (Sec. 4.5).

Three layers per episode on a ``HAZARD_RES`` m grid, all in [0, 1]:

* thermal: heat readings (robot-frame points) projected at the estimated pose, kept as a
  running mean per cell;
* gas: point readings at the robot kept as a bounded sample set (one sample per
  ``GAS_SAMPLE_SPACING`` m travelled, at most ``GAS_MAX_SAMPLES``) and interpolated by
  ordinary kriging (``pykrige``) every ``KRIGE_PERIOD`` s on a window around the robot;
* water: depth readings at the robot, normalised by ``HazardConfig.water_hazard_depth``.

The composite combines the layers with the noisy-or ``1 - prod(1 - h)`` of the simulator's
c_haz (``ucmesl_cli.sim.hazards``), water weighted by ``water_hazard_weight``; unstable zones
have no sensor and are absent. Unobserved cells are 0. h_t is the mean of H_haz over the
*observed* cells (any layer has a reading) whose centres lie within ``hazard_radius``, 0 when
none is: cells the sensors have not reached yet say nothing about the hazard, and averaging
them in as zeros would dilute h_t below Rule 1's threshold in any pocket (PAPER-NOTES 12).
Batch on axis 0; grids follow the ``ucmesl_cli.sim.world`` convention.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pykrige.ok import OrdinaryKriging

from ucmesl_cli._jit import njit
from ucmesl_cli.config import Config
from ucmesl_cli.estimation.victims import grid_shapes, grow_rows
from ucmesl_cli.rowsel import per_episode, selected_rows

HAZARD_RES = 0.25
"""Cell size of the hazard layers in m (ours; the occupancy grid is 0.1 m)."""
THERMAL_MEMORY = 10
"""A thermal cell is the running mean of at most its last ~this many readings (ours)."""
WATER_RADIUS = 0.3
"""A depth reading is written to cells within this many metres of the robot (ours)."""
GAS_MAX_SAMPLES = 64
"""Gas samples kept per episode; the oldest is dropped (ours)."""
GAS_SAMPLE_SPACING = 1.0
"""A new gas sample every this many metres travelled (ours)."""
GAS_MERGE_RADIUS = 0.25
"""A sample this close to a kept one replaces it, keeping the kriging system regular (ours)."""
GAS_FLOOR = 0.05
"""While every nearby sample is below this (or 3 reading sigmas), the window is set to 0 and
kriging is skipped (ours; most of an arena holds no gas)."""
GAS_SURPRISE = 0.2
"""A sample differing this much from the layer triggers kriging at once (ours)."""
KRIGE_PERIOD = 5.0
"""Kriging period per episode in s (ours)."""
KRIGE_HALF_WIDTH = 3.0
"""Half-width in m of the square window kriged around the robot (ours; > hazard_radius)."""
KRIGE_MAX_SAMPLES = 24
"""Kriging uses at most this many samples, the nearest to the robot (ours; cost ~ samples)."""
KRIGE_MIN_SAMPLES = 3
"""Fewer samples than this: the window takes the sample mean (ours)."""
KRIGE_PSILL = 0.05
"""Partial sill of the fixed Gaussian variogram of the gas field (ours)."""
KRIGE_RANGE = 4.0
"""Range in m of that variogram (ours; a few plume radii, HazardConfig.gas_radius0)."""


def krige(samples: np.ndarray, xs: np.ndarray, ys: np.ndarray, nugget: float = 1e-3,
          ) -> np.ndarray:
    """Ordinary kriging of point samples on a grid (Sec. 4.5), values clipped to [0, 1].

    The variogram is fixed (Gaussian, KRIGE_PSILL, KRIGE_RANGE) rather than fitted: 64
    samples along a path fit it poorly, and a fixed model keeps a solve near a millisecond.

    Args:
        samples: (m, 3) x, y, value.
        xs: (nx,) grid x coordinates.
        ys: (ny,) grid y coordinates.
        nugget: variogram nugget, the variance of a reading's noise.

    Returns:
        (ny, nx) kriged values.
    """
    if len(samples) < KRIGE_MIN_SAMPLES:
        mean = float(np.mean(samples[:, 2])) if len(samples) else 0.0
        return np.full((len(ys), len(xs)), np.clip(mean, 0.0, 1.0))
    ok = OrdinaryKriging(samples[:, 0], samples[:, 1], samples[:, 2],
                         variogram_model="gaussian",
                         variogram_parameters={"psill": KRIGE_PSILL, "range": KRIGE_RANGE,
                                               "nugget": nugget})
    z, _ = ok.execute("grid", xs, ys, backend="vectorized")
    return np.clip(np.asarray(z), 0.0, 1.0)


UNOBSERVED = -np.inf
"""H_haz as kept for a cell no layer has a reading of (the noisy-or of readings is never -inf)."""


@njit(cache=True, inline="always")
def _noisy_or(t, g, w, water_weight):  # pragma: no cover
    """H_haz of one cell from its thermal, gas and water values (Sec. 4.5)."""
    return 1.0 - ((1.0 - t) * (1.0 - g) * (1.0 - water_weight * w))


@njit(cache=True, inline="always")
def _project_row(layer, count, haz, gas, water, bare, water_weight, shapes, res, poses,
                 points, max_range, memory, b):  # pragma: no cover
    """Running-mean update of row b's thermal layer from its robot-frame points (M, 3); the
    composite ``haz`` follows where the cell's value changed or was first read (elsewhere the
    noisy-or of the same three values is the one kept). In a ``bare`` row every gas and water
    value is 0, so the noisy-or takes 0 for them instead of reading them."""
    c, s = np.cos(poses[b, 2]), np.sin(poses[b, 2])
    for k in range(points.shape[1]):
        px, py, val = points[b, k, 0], points[b, k, 1], points[b, k, 2]
        if not (np.isfinite(px) and np.isfinite(py) and np.isfinite(val)):
            continue
        if px * px + py * py > max_range * max_range:
            continue
        wx = poses[b, 0] + c * px - s * py
        wy = poses[b, 1] + s * px + c * py
        ix, iy = int(np.floor(wx / res)), int(np.floor(wy / res))
        if ix < 0 or iy < 0 or ix >= shapes[b, 1] or iy >= shapes[b, 0]:
            continue
        n_old, old = count[b, iy, ix], layer[b, iy, ix]
        nc = min(n_old + 1, memory)
        count[b, iy, ix] = nc
        t = old + (min(max(val, 0.0), 1.0) - old) / nc
        layer[b, iy, ix] = t
        if n_old == 0 or t != old:
            if bare[b]:
                haz[b, iy, ix] = _noisy_or(t, 0.0, 0.0, water_weight)
            else:
                haz[b, iy, ix] = _noisy_or(t, gas[b, iy, ix], water[b, iy, ix], water_weight)


@njit(cache=True, inline="always")
def _splat_row(layer, count, haz, thermal, gas, bare, water_weight, shapes, res, poses,
               level, radius, memory, b):  # pragma: no cover
    """Running-mean update of row b's water layer with its normalised depth reading
    ``level``; the composite ``haz`` follows where a cell's value changed or was first read,
    and a row that writes a water value other than 0 is no longer ``bare``."""
    x, y = poses[b, 0], poses[b, 1]
    for iy in range(max(int((y - radius) / res), 0), min(int((y + radius) / res) + 1,
                                                         shapes[b, 0])):
        for ix in range(max(int((x - radius) / res), 0), min(int((x + radius) / res) + 1,
                                                             shapes[b, 1])):
            if ((ix + 0.5) * res - x) ** 2 + ((iy + 0.5) * res - y) ** 2 > radius * radius:
                continue
            n_old, old = count[b, iy, ix], layer[b, iy, ix]
            nc = min(n_old + 1, memory)
            count[b, iy, ix] = nc
            w = old + (level - old) / nc
            layer[b, iy, ix] = w
            if w != 0.0:
                bare[b] = False
            if n_old == 0 or w != old:
                haz[b, iy, ix] = _noisy_or(thermal[b, iy, ix], gas[b, iy, ix], w, water_weight)


@njit(cache=True, inline="always")
def _sample_row(samples, n_samples, next_slot, last_sample, dirty, last_krige, gas_layer,
                shapes, res, x, y, value, b):  # pragma: no cover
    """Keep the gas reading ``value`` at (x, y) as a sample of row b: it replaces a kept
    sample within GAS_MERGE_RADIUS (the nearest, the first of equals), else it is added, or
    it replaces the oldest when GAS_MAX_SAMPLES are kept; one that differs from the layer by
    more than GAS_SURPRISE makes kriging due at once."""
    m = n_samples[b]
    best, best_d = -1, np.inf
    for j in range(m):
        d = np.hypot(samples[b, j, 0] - x, samples[b, j, 1] - y)
        if best < 0 or d < best_d:
            best, best_d = j, d
    if m and best_d < GAS_MERGE_RADIUS:
        slot = best
    elif m < GAS_MAX_SAMPLES:
        slot = m
        n_samples[b] = m + 1
    else:
        slot = next_slot[b]
        next_slot[b] = (slot + 1) % GAS_MAX_SAMPLES
    samples[b, slot, 0] = x
    samples[b, slot, 1] = y
    samples[b, slot, 2] = value
    last_sample[b, 0] = x
    last_sample[b, 1] = y
    dirty[b] = True
    ix = min(max(int(x / res), 0), shapes[b, 1] - 1)
    iy = min(max(int(y / res), 0), shapes[b, 0] - 1)
    if abs(gas_layer[b, iy, ix] - value) > GAS_SURPRISE:
        last_krige[b] = -np.inf


@njit(cache=True)
def _update_kernel(thermal, thermal_n, haz, gas_layer, water_layer, water_n, bare,
                   water_weight, shapes, res, poses, points, max_range, memory, water,
                   water_depth, radius, gas, samples, n_samples, next_slot, last_sample, dirty,
                   last_krige, clock, active):  # pragma: no cover
    """One step of hazard readings for the ``active`` rows, row by row: the thermal points
    (B, M, 3), the water depth (B,) normalised by ``water_depth`` and clipped to [0, 1], and a
    gas sample (B,) every GAS_SAMPLE_SPACING m travelled. Returns the rows whose kriging is
    due (ascending): a new sample since the last kriging, KRIGE_PERIOD s after it."""
    due = np.empty(poses.shape[0], dtype=np.int64)
    n_due = 0
    for b in range(poses.shape[0]):
        if not active[b]:
            continue
        _project_row(thermal, thermal_n, haz, gas_layer, water_layer, bare, water_weight,
                     shapes, res, poses, points, max_range, memory, b)
        level = water[b] / water_depth
        level = 0.0 if level < 0.0 else (1.0 if level > 1.0 else level)
        _splat_row(water_layer, water_n, haz, thermal, gas_layer, bare, water_weight, shapes,
                   res, poses, level, radius, memory, b)
        x, y = poses[b, 0], poses[b, 1]
        if np.hypot(x - last_sample[b, 0], y - last_sample[b, 1]) >= GAS_SAMPLE_SPACING:
            _sample_row(samples, n_samples, next_slot, last_sample, dirty, last_krige,
                        gas_layer, shapes, res, x, y, gas[b], b)
        if dirty[b] and clock[b] - last_krige[b] >= KRIGE_PERIOD:
            due[n_due] = b
            n_due += 1
    return due[:n_due]


@njit(cache=True)
def _composite_rows(thermal, gas, water, water_weight, thermal_n, water_n, gas_seen, rows,
                    iy0, iy1, ix0, ix1, haz):  # pragma: no cover
    """haz[b] over [iy0, iy1) x [ix0, ix1) for b in rows, from the layers: the noisy-or where
    a layer has a reading (:meth:`HazardMap.observed`), ``UNOBSERVED`` elsewhere."""
    for i in range(rows.size):
        b = rows[i]
        for iy in range(iy0, iy1):
            for ix in range(ix0, ix1):
                if thermal_n[b, iy, ix] > 0 or water_n[b, iy, ix] > 0 or gas_seen[b, iy, ix]:
                    haz[b, iy, ix] = _noisy_or(thermal[b, iy, ix], gas[b, iy, ix],
                                               water[b, iy, ix], water_weight)
                else:
                    haz[b, iy, ix] = -np.inf


@njit(cache=True)
def _disk_mean(haz, shapes, res, positions, radius, rows, out):  # pragma: no cover
    """out[b] for b in rows: the mean of the kept composite ``haz`` (the noisy-or of thermal,
    gas and w * water) over the observed cells within radius (``UNOBSERVED`` marks the
    others), reading only the cells of the disc, row by row, left to right."""
    for i in range(rows.size):
        b = rows[i]
        out[b] = 0.0
        x, y = positions[b, 0], positions[b, 1]
        total, count = 0.0, 0
        for iy in range(max(int(np.floor((y - radius) / res)), 0),
                        min(int((y + radius) / res) + 1, shapes[b, 0])):
            cy = (iy + 0.5) * res
            for ix in range(max(int(np.floor((x - radius) / res)), 0),
                            min(int((x + radius) / res) + 1, shapes[b, 1])):
                cx = (ix + 0.5) * res
                if (cx - x) ** 2 + (cy - y) ** 2 > radius * radius:
                    continue
                h = haz[b, iy, ix]
                if h == -np.inf:
                    continue
                total += h
                count += 1
        if count:
            out[b] = total / count


class HazardMap:
    """Per-episode estimated hazard layers and the composite H_haz (Sec. 4.5).

    Args:
        n: number of episodes B.
        sizes: (W, H) arena size in m (``World.size``), one for all or (B, 2).
        cfg: the whole config; reads ``maps.hazard_radius``, ``hazards`` and ``detectors``.
        res: cell size in m.
    """

    def __init__(self, n: int, sizes: np.ndarray | Sequence, cfg: Config, *,
                 res: float = HAZARD_RES) -> None:
        self.n, self.res = n, float(res)
        self.shapes = grid_shapes(n, sizes, self.res)
        ny, nx = self.shapes.max(axis=0)
        self.thermal = np.zeros((n, ny, nx))
        """(B, ny, nx) heat layer in [0, 1]."""
        self.gas = np.zeros((n, ny, nx))
        """(B, ny, nx) kriged gas layer in [0, 1]."""
        self.water = np.zeros((n, ny, nx))
        """(B, ny, nx) water depth / water_hazard_depth, in [0, 1]."""
        self._thermal_n = np.zeros((n, ny, nx), dtype=np.int64)
        self._gas_seen = np.zeros((n, ny, nx), dtype=bool)
        self._water_n = np.zeros((n, ny, nx), dtype=np.int64)
        self._haz = np.full((n, ny, nx), UNOBSERVED)
        self._bare = np.ones(n, dtype=bool)
        # H_haz of every cell as the update kernels leave it (UNOBSERVED where no layer has a
        # reading), so that h_t reads one array instead of six; refresh() after writing the
        # layers directly. _bare[b]: every gas and water value of row b is 0 (or -0).
        self.hazard_radius = cfg.maps.hazard_radius
        self.water_depth = cfg.hazards.water_hazard_depth
        self.water_weight = cfg.hazards.water_hazard_weight
        self.thermal_range = cfg.detectors.thermal_map_range
        self.nugget = max(cfg.detectors.gas_noise ** 2, 1e-6)
        self.gas_floor = max(GAS_FLOOR, 3.0 * cfg.detectors.gas_noise)
        self.samples = np.zeros((n, GAS_MAX_SAMPLES, 3))
        """(B, GAS_MAX_SAMPLES, 3) gas samples x, y, value; the first ``n_samples`` are used."""
        self.n_samples = np.zeros(n, dtype=np.int64)
        self._next = np.zeros(n, dtype=np.int64)
        self._last_sample = np.full((n, 2), np.inf)
        # Every episode's kriging clock starts at its own t = 0, whatever its slot, so its
        # gas layer is kriged when it would be alone (docs/deviations.md, "An episode is the
        # same in any chunk layout").
        self._last_krige = np.zeros(n)
        self._dirty = np.zeros(n, dtype=bool)
        self.krige_calls = 0
        """Kriging solves so far (for profiling)."""

    def reset_rows(self, rows: np.ndarray, sizes: np.ndarray) -> None:
        """Episodes ``rows`` start again with empty layers in arenas of ``sizes`` (per row)."""
        rows = np.asarray(rows, dtype=np.int64)
        self.shapes[rows] = grid_shapes(rows.size, sizes, self.res)
        ny, nx = (int(v) for v in self.shapes.max(axis=0))
        for name in ("thermal", "gas", "water", "_thermal_n", "_gas_seen", "_water_n", "_haz"):
            empty = UNOBSERVED if name == "_haz" else 0
            grid = grow_rows(getattr(self, name), ny, nx, fill=empty)
            grid[rows] = empty
            setattr(self, name, grid)
        self._bare[rows] = True
        self.samples[rows] = 0.0
        self.n_samples[rows] = 0
        self._next[rows] = 0
        self._last_sample[rows] = np.inf
        self._last_krige[rows] = 0.0
        self._dirty[rows] = False

    def update(self, est_poses: np.ndarray, thermal_points: np.ndarray, gas: np.ndarray,
               water: np.ndarray, t: float | np.ndarray,
               active: np.ndarray | None = None) -> None:
        """Integrate one step of hazard readings at the estimated poses.

        Args:
            est_poses: (B, 3) estimated poses.
            thermal_points: (B, M, 3) robot-frame x, y, heat in [0, 1]; NaN rows are unseen.
            gas: (B,) gas reading at the robot in [0, 1].
            water: (B,) water depth at the robot in m.
            t: time in s, one for all or (B,) per episode clock.
            active: (B,) bool; inactive episodes are left untouched.
        """
        n = self.n
        active = (np.ones(n, dtype=bool) if active is None
                  else np.ascontiguousarray(active, dtype=bool))
        poses = np.ascontiguousarray(est_poses, dtype=np.float64)
        pts = np.asarray(thermal_points, dtype=np.float64)
        if pts.size == 0:
            pts = np.zeros((n, 0, 3))
        # The water level's clip keeps a -0.0 that np.clip may turn into 0.0: the running
        # mean gives the same value either way (level - old is -old, or a zero of either
        # sign with old = 0, and 0 + -0.0 is 0.0).
        clock = per_episode(t, n)
        due = _update_kernel(self.thermal, self._thermal_n, self._haz, self.gas, self.water,
                             self._water_n, self._bare, self.water_weight, self.shapes,
                             self.res, poses, pts, self.thermal_range, THERMAL_MEMORY,
                             np.ascontiguousarray(water, dtype=np.float64), self.water_depth,
                             WATER_RADIUS, np.ascontiguousarray(gas, dtype=np.float64),
                             self.samples, self.n_samples, self._next, self._last_sample,
                             self._dirty, self._last_krige, clock, active)
        if due.size:
            for b in due.tolist():
                self._krige(b, poses[b])
                self._last_krige[b] = clock[b]

    def _krige(self, b: int, pose: np.ndarray) -> None:
        """Re-estimate the gas layer of episode b on the window around ``pose``."""
        ny, nx = self.shapes[b]
        h = KRIGE_HALF_WIDTH
        ix0, ix1 = max(int((pose[0] - h) / self.res), 0), min(int((pose[0] + h) / self.res), nx - 1)
        iy0, iy1 = max(int((pose[1] - h) / self.res), 0), min(int((pose[1] + h) / self.res), ny - 1)
        if ix0 > ix1 or iy0 > iy1:
            return
        s = self.samples[b, :self.n_samples[b]]
        self._dirty[b] = False
        self._gas_seen[b, iy0:iy1 + 1, ix0:ix1 + 1] = True
        window = self.gas[b, iy0:iy1 + 1, ix0:ix1 + 1]
        d = np.hypot(s[:, 0] - pose[0], s[:, 1] - pose[1])
        s = s[np.argsort(d)[:KRIGE_MAX_SAMPLES]]
        if not np.any(s[:, 2] >= self.gas_floor):
            window[:] = 0.0
        else:
            xs = (np.arange(ix0, ix1 + 1) + 0.5) * self.res
            ys = (np.arange(iy0, iy1 + 1) + 0.5) * self.res
            window[:] = krige(s, xs, ys, self.nugget)
            self.krige_calls += 1
            if window.any():
                self._bare[b] = False
        _composite_rows(self.thermal, self.gas, self.water, self.water_weight, self._thermal_n,
                        self._water_n, self._gas_seen, np.array([b]), iy0, iy1 + 1, ix0, ix1 + 1,
                        self._haz)

    def refresh(self, rows: np.ndarray | None = None) -> None:
        """Recompute the kept composite H_haz of episodes ``rows`` (default all) from their
        layers. :meth:`update` and :meth:`reset_rows` keep it themselves; call this after
        writing ``thermal``, ``gas``, ``water`` or the reading counts directly, before
        :meth:`local_hazard`."""
        rows = (np.arange(self.n, dtype=np.int64) if rows is None
                else np.asarray(rows, dtype=np.int64).reshape(-1))
        _composite_rows(self.thermal, self.gas, self.water, self.water_weight, self._thermal_n,
                        self._water_n, self._gas_seen, rows, 0, self._haz.shape[1], 0,
                        self._haz.shape[2], self._haz)
        self._bare[rows] = ~(self.gas[rows].any(axis=(1, 2)) | self.water[rows].any(axis=(1, 2)))

    def composite(self) -> np.ndarray:
        """(B, ny, nx) H_haz: noisy-or of thermal, gas and weighted water (Sec. 4.5)."""
        return 1.0 - (1.0 - self.thermal) * (1.0 - self.gas) * (1.0 - self.water_weight
                                                                 * self.water)

    def local_hazard(self, est_positions: np.ndarray, rows: np.ndarray | None = None,
                     out: np.ndarray | None = None) -> np.ndarray:
        """(B,) h_t: mean H_haz over cells within ``hazard_radius`` of each position (Sec. 4.5).

        With ``rows`` (indices) only those episodes are computed, into ``out`` (B,) float64,
        whose other entries are kept."""
        pos = np.ascontiguousarray(np.asarray(est_positions)[:, :2], dtype=np.float64)
        which, out = selected_rows(self.n, rows, out, (self.n,), np.float64, "local_hazard")
        _disk_mean(self._haz, self.shapes, self.res, pos, self.hazard_radius, which, out)
        return out

    def observed(self) -> np.ndarray:
        """(B, ny, nx) bool: cells with a thermal or water reading, or inside a kriged window."""
        return (self._thermal_n > 0) | (self._water_n > 0) | self._gas_seen
