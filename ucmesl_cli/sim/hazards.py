"""Ground-truth hazard fields h(p, t) of a batch of worlds (Sec. 3.1, 4.5, 7.1).

Four components, each in [0, 1]:

* ``heat``: heat pockets, ``intensity * exp(-d^2 / (2 r^2))`` (Sec. 7.1).
* ``gas``: toxic plumes, a diffusing Gaussian puff per source (Sec. 3.1 "hazard diffusion"):
  zero before the release time, ``sigma^2(t) = r0^2 + 2 D (t - t_rel)``, peak scaled by
  ``r0^2 / sigma^2`` so that the 2-D integral (the released mass) stays constant.
* ``water``: ``depth / water_hazard_depth * water_hazard_weight`` from the world's depth grid.
* ``unstable``: structural zones, full intensity inside the radius with a smooth edge.

Sources of one component and the components themselves are combined with the noisy-or
``1 - prod(1 - h)``: it stays in [0, 1], equals a lone source's value (a heat pocket of peak
0.9 reads 0.9 at its centre), and overlapping hazards compound instead of the weaker one
being ignored, as ``max`` would do.

The B worlds' sources are packed into padded arrays so that one numba kernel evaluates any
set of (episode, point) pairs: the robots' positions each step, the thermal sample points of
:func:`ucmesl_cli.sim.detectors.hazard_readings`, or a whole grid of one episode for plots.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli._jit import njit
from ucmesl_cli.config import HazardConfig
from ucmesl_cli.sim.world import World

HAZARD_COMPONENTS = ("heat", "gas", "water", "unstable")
"""Component names, in the column order of :meth:`HazardField.evaluate`."""

HEAT, GAS, WATER, UNSTABLE = range(4)  # column indices of HAZARD_COMPONENTS

UNSTABLE_EDGE = 0.3
"""Width in m of the smoothstep fall-off outside an unstable zone's radius (ours)."""


@njit(cache=True)
def _grid_lookup(values: np.ndarray, res: np.ndarray, shape: np.ndarray, b: int,
                 x: float, y: float) -> float:
    # Same nearest-cell rule as World.grid_value: truncate, then clamp to the episode's grid.
    ix = min(max(int(x / res[b]), 0), shape[b, 1] - 1)
    iy = min(max(int(y / res[b]), 0), shape[b, 0] - 1)
    return values[b, iy, ix]


@njit(cache=True)
def _lookup_kernel(values: np.ndarray, res: np.ndarray, shape: np.ndarray, bidx: np.ndarray,
                   points: np.ndarray) -> np.ndarray:
    out = np.empty(bidx.shape[0])
    for i in range(bidx.shape[0]):
        out[i] = _grid_lookup(values, res, shape, bidx[i], points[i, 0], points[i, 1])
    return out


class PackedGrids:
    """One ``water_res`` grid per episode (water depth, smoke), padded to a common shape.

    Lookups follow :meth:`World.grid_value` (nearest cell, clamped to the episode's own grid).
    """

    def __init__(self, grids: list[np.ndarray], res: np.ndarray) -> None:
        """Args:
            grids: B arrays of shape (ny_b, nx_b).
            res: (B,) cell size of each grid in m.
        """
        if len(grids) == 0:
            raise ValueError("PackedGrids needs at least one grid")
        shape = np.array([g.shape for g in grids], dtype=np.int64).reshape(len(grids), 2)
        self.values = np.zeros((len(grids), shape[:, 0].max(), shape[:, 1].max()))
        for b, g in enumerate(grids):
            self.values[b, : g.shape[0], : g.shape[1]] = g
        self.res = np.ascontiguousarray(res, dtype=np.float64)
        self.shape = shape

    @classmethod
    def from_worlds(cls, worlds: list[World], attr: str) -> PackedGrids:
        """Pack ``getattr(world, attr)`` (e.g. ``"water_depth"``, ``"smoke"``) of each world."""
        return cls([np.asarray(getattr(w, attr), dtype=np.float64) for w in worlds],
                   np.array([w.water_res for w in worlds], dtype=np.float64))

    def lookup(self, bidx: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Grid values at (N, 2) world points of episodes ``bidx`` (N,) -> (N,)."""
        return _lookup_kernel(self.values, self.res, self.shape,
                              np.ascontiguousarray(bidx, dtype=np.int64),
                              np.ascontiguousarray(points, dtype=np.float64))


_NEGLIGIBLE = 40.0
"""A Gaussian source is skipped where d^2 / (2 sigma^2) exceeds this (it adds < exp(-40))."""


@njit(cache=True, inline="always")
def _heat_at(heat: np.ndarray, n_heat: np.ndarray, b: int, x: float, y: float) -> float:
    """The heat component at (x, y) of episode b (noisy-or of its pockets, Sec. 7.1)."""
    keep = 1.0
    for k in range(n_heat[b]):
        dx = x - heat[b, k, 0]
        dy = y - heat[b, k, 1]
        two_r_sq = 2.0 * heat[b, k, 2] * heat[b, k, 2]
        d_sq = dx * dx + dy * dy
        if d_sq < _NEGLIGIBLE * two_r_sq:
            h = heat[b, k, 3] * np.exp(-d_sq / two_r_sq)
            keep *= 1.0 - min(max(h, 0.0), 1.0)
    return 1.0 - keep


@njit(cache=True, inline="always")
def _gas_at(plumes: np.ndarray, n_plumes: np.ndarray, r0_sq: float, diffusion: float,
            t: float, b: int, x: float, y: float) -> float:
    """The gas component at (x, y) of episode b at its time t (noisy-or of its plumes)."""
    keep = 1.0
    for k in range(n_plumes[b]):
        age = t - plumes[b, k, 3]
        if age < 0.0:
            continue
        # Sec. 3.1 hazard diffusion: sigma^2 grows linearly, mass r0^2 * peak conserved.
        var = r0_sq + 2.0 * diffusion * age
        dx = x - plumes[b, k, 0]
        dy = y - plumes[b, k, 1]
        d_sq = dx * dx + dy * dy
        if d_sq < _NEGLIGIBLE * 2.0 * var:
            h = plumes[b, k, 2] * (r0_sq / var) * np.exp(-d_sq / (2.0 * var))
            keep *= 1.0 - min(max(h, 0.0), 1.0)
    return 1.0 - keep


@njit(cache=True)
def _points_kernel(heat: np.ndarray, n_heat: np.ndarray, unstable: np.ndarray,
                   n_unstable: np.ndarray, plumes: np.ndarray, n_plumes: np.ndarray,
                   water: np.ndarray, water_res: np.ndarray, water_shape: np.ndarray,
                   params: np.ndarray, t: np.ndarray, bidx: np.ndarray,
                   points: np.ndarray) -> np.ndarray:
    """(N, 5): heat, gas, water, unstable components and the raw depth at points of bidx;
    ``t`` (B,) is each episode's own clock."""
    r0_sq = params[0] * params[0]
    diffusion, water_depth_ref, water_weight, edge = params[1], params[2], params[3], params[4]
    out = np.empty((bidx.shape[0], 5))
    for i in range(bidx.shape[0]):
        b = bidx[i]
        x = points[i, 0]
        y = points[i, 1]
        out[i, 0] = _heat_at(heat, n_heat, b, x, y)
        out[i, 1] = _gas_at(plumes, n_plumes, r0_sq, diffusion, t[b], b, x, y)
        depth = _grid_lookup(water, water_res, water_shape, b, x, y)
        out[i, 2] = min(max(depth / water_depth_ref, 0.0), 1.0) * water_weight
        out[i, 4] = depth
        keep = 1.0
        for k in range(n_unstable[b]):
            dx = x - unstable[b, k, 0]
            dy = y - unstable[b, k, 1]
            reach = unstable[b, k, 2] + edge
            d_sq = dx * dx + dy * dy
            if d_sq < reach * reach:
                s = min(max((reach - np.sqrt(d_sq)) / edge, 0.0), 1.0)
                h = unstable[b, k, 3] * s * s * (3.0 - 2.0 * s)  # smoothstep edge
                keep *= 1.0 - min(max(h, 0.0), 1.0)
        out[i, 3] = 1.0 - keep
    return out


@njit(cache=True)
def _cost_harm_kernel(heat: np.ndarray, n_heat: np.ndarray, unstable: np.ndarray,
                      n_unstable: np.ndarray, plumes: np.ndarray, n_plumes: np.ndarray,
                      water: np.ndarray, water_res: np.ndarray, water_shape: np.ndarray,
                      params: np.ndarray, t: np.ndarray, bidx: np.ndarray,
                      points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """c_haz and its harmful part (the noisy-or of :func:`composite`, the product taken
    left to right as ``np.prod`` does) at points of bidx -> (N,), (N,)."""
    comp = _points_kernel(heat, n_heat, unstable, n_unstable, plumes, n_plumes, water,
                          water_res, water_shape, params, t, bidx, points)
    n = comp.shape[0]
    cost = np.empty(n)
    harm = np.empty(n)
    for i in range(n):
        keep = 1.0
        keep_harm = 1.0
        for k in range(4):
            f = 1.0 - min(max(comp[i, k], 0.0), 1.0)
            keep *= f
            if k != WATER:
                keep_harm *= f
        cost[i] = 1.0 - keep
        harm[i] = 1.0 - keep_harm
    return cost, harm


@njit(cache=True)
def _local_kernel(heat: np.ndarray, n_heat: np.ndarray, unstable: np.ndarray,
                  n_unstable: np.ndarray, plumes: np.ndarray, n_plumes: np.ndarray,
                  water: np.ndarray, water_res: np.ndarray, water_shape: np.ndarray,
                  params: np.ndarray, t: np.ndarray, poses: np.ndarray, local: np.ndarray,
                  rows: np.ndarray) -> np.ndarray:
    """(k, M, 5) components at robot-frame points (M, 2) around the robots ``rows`` (k,)."""
    k, m = rows.size, local.shape[0]
    bidx = np.empty(k * m, dtype=np.int64)
    world = np.empty((k * m, 2))
    for i in range(k):
        b = rows[i]
        c = np.cos(poses[b, 2])
        s = np.sin(poses[b, 2])
        for j in range(m):
            bidx[i * m + j] = b
            world[i * m + j, 0] = poses[b, 0] + c * local[j, 0] - s * local[j, 1]
            world[i * m + j, 1] = poses[b, 1] + s * local[j, 0] + c * local[j, 1]
    out = _points_kernel(heat, n_heat, unstable, n_unstable, plumes, n_plumes, water,
                         water_res, water_shape, params, t, bidx, world)
    return out.reshape(k, m, 5)


@njit(cache=True)
def _readings_kernel(heat, n_heat, plumes, n_plumes, water, water_res, water_shape, params, t,
                     poses, local, rows, ranges, ray, lidar_true, noise, gas_noise, thermal,
                     gas, depth):  # pragma: no cover
    """The point hazard sensors of the robots ``rows`` (k,), written into their rows of
    thermal (B, M, 3), gas and depth (B,). A thermal sample (robot-frame ``local[j]``,
    ``j < M``) farther than its nearest ray's true range ``lidar_true[b, ray[j]]`` is
    occluded (a NaN row; a NaN range hides nothing), the others read x, y and the heat
    there; the robot's own point ``local[M]`` gives the gas reading (plus ``gas_noise *
    noise``, clipped to [0, 1]) and the water depth. The points are placed as in
    :func:`_local_kernel`. Returns False (and writes nothing) if a row is out of range."""
    n, m = poses.shape[0], ranges.size
    for i in range(rows.size):
        if rows[i] < 0 or rows[i] >= n:
            return False
    r0_sq = params[0] * params[0]
    diffusion = params[1]
    for i in range(rows.size):
        b = rows[i]
        c = np.cos(poses[b, 2])
        s = np.sin(poses[b, 2])
        for j in range(m):
            if ranges[j] > lidar_true[b, ray[j]]:
                thermal[b, j, 0] = np.nan
                thermal[b, j, 1] = np.nan
                thermal[b, j, 2] = np.nan
            else:
                x = poses[b, 0] + c * local[j, 0] - s * local[j, 1]
                y = poses[b, 1] + s * local[j, 0] + c * local[j, 1]
                thermal[b, j, 0] = local[j, 0]
                thermal[b, j, 1] = local[j, 1]
                thermal[b, j, 2] = _heat_at(heat, n_heat, b, x, y)
        x = poses[b, 0] + c * local[m, 0] - s * local[m, 1]
        y = poses[b, 1] + s * local[m, 0] + c * local[m, 1]
        g = _gas_at(plumes, n_plumes, r0_sq, diffusion, t[b], b, x, y) + gas_noise * noise[i]
        gas[b] = 0.0 if g < 0.0 else (1.0 if g > 1.0 else g)  # np.clip (g is never -0.0)
        depth[b] = _grid_lookup(water, water_res, water_shape, b, x, y)
    return True


def _pack_sources(arrays: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """B (n_b, 4) source tables -> (B, max n_b, 4) padded (radius 1, inert) and counts (B,)."""
    counts = np.array([a.shape[0] for a in arrays], dtype=np.int64)
    packed = np.zeros((len(arrays), max(int(counts.max(initial=0)), 1), 4))
    packed[:, :, 2] = 1.0
    for b, a in enumerate(arrays):
        packed[b, : a.shape[0]] = a
    return packed, counts


class HazardField:
    """The hazard sources of B worlds, evaluated in batch (Sec. 3.1, 4.5).

    Attributes:
        n: batch size B.
    """

    def __init__(self, heat: list[np.ndarray], unstable: list[np.ndarray],
                 plumes: list[np.ndarray], water: PackedGrids, cfg: HazardConfig) -> None:
        """Args:
            heat: B (P_b, 4) tables x, y, radius, intensity.
            unstable: B (U_b, 4) tables x, y, radius, intensity.
            plumes: B (G_b, 4) tables x, y, peak, release time in s.
            water: the B water-depth grids.
            cfg: the hazard constants (gas diffusion, plume r0, water scaling).
        """
        if not len(heat) == len(unstable) == len(plumes) == water.values.shape[0]:
            raise ValueError("heat, unstable, plumes and water must cover the same B worlds")
        if cfg.gas_radius0 <= 0 or cfg.gas_diffusion < 0 or cfg.water_hazard_depth <= 0:
            raise ValueError("hazards.gas_radius0 and water_hazard_depth must be > 0 and "
                             "gas_diffusion >= 0")
        for name, tables in (("heat", heat), ("unstable", unstable)):
            if any(np.any(np.asarray(a)[:, 2] <= 0) for a in tables if len(a)):
                raise ValueError(f"{name} radii must be > 0")
        self.n = len(heat)
        self.cfg = cfg
        self._heat, self._n_heat = _pack_sources([np.asarray(a, float).reshape(-1, 4) for a in heat])
        self._unstable, self._n_unstable = _pack_sources(
            [np.asarray(a, float).reshape(-1, 4) for a in unstable])
        self._plumes, self._n_plumes = _pack_sources(
            [np.asarray(a, float).reshape(-1, 4) for a in plumes])
        self._water = water
        self._params = np.array([cfg.gas_radius0, cfg.gas_diffusion, cfg.water_hazard_depth,
                                 cfg.water_hazard_weight, UNSTABLE_EDGE])
        self._all = np.arange(self.n, dtype=np.int64)

    @classmethod
    def from_worlds(cls, worlds: list[World], cfg: HazardConfig) -> HazardField:
        """Pack the heat pockets, unstable zones, plumes and water grids of B worlds."""
        return cls([w.heat_pockets for w in worlds], [w.unstable_zones for w in worlds],
                   [w.plumes for w in worlds], PackedGrids.from_worlds(worlds, "water_depth"),
                   cfg)

    def _sources(self) -> tuple:
        return (self._heat, self._n_heat, self._unstable, self._n_unstable, self._plumes,
                self._n_plumes, self._water.values, self._water.res, self._water.shape,
                self._params)

    def clock(self, t: float | np.ndarray) -> np.ndarray:
        """(B,) episode times from one mission time or a (B,) array of per-episode times."""
        arr = np.asarray(t, dtype=np.float64)
        if arr.shape == (self.n,) and arr.flags.c_contiguous:
            return arr  # the kernels only read it
        if arr.ndim and arr.shape != (self.n,):
            raise ValueError(f"t must be a scalar or have shape ({self.n},), got {arr.shape}")
        return np.ascontiguousarray(np.broadcast_to(arr, (self.n,)))

    def _kernel(self, bidx: np.ndarray, points: np.ndarray, t: float | np.ndarray) -> np.ndarray:
        return _points_kernel(*self._sources(), self.clock(t), bidx, points)

    def evaluate_local(self, poses: np.ndarray, local: np.ndarray,
                       t: float | np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Components at the same robot-frame points around each of the B robots.

        Args:
            poses: (B, 3) robot poses x, y, theta.
            local: (M, 2) points in the robot frame (x forward, y left).
            t: time in s, one for all or (B,) per episode.
            rows: only around these robots (indices; default all).

        Returns:
            (B, M, 5) (or (k, M, 5) in ``rows`` order): the four :data:`HAZARD_COMPONENTS`,
            then the water depth in m.
        """
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        if poses.shape != (self.n, 3):
            raise ValueError(f"poses must have shape ({self.n}, 3), got {poses.shape}")
        local = np.ascontiguousarray(local, dtype=np.float64).reshape(-1, 2)
        if rows is None:
            rows = self._all
        else:
            rows = np.ascontiguousarray(rows, dtype=np.int64).reshape(-1)
            if rows.size and (rows.min() < 0 or rows.max() >= self.n):
                raise ValueError(f"rows must be episode indices in [0, {self.n})")
        return _local_kernel(*self._sources(), self.clock(t), poses, local, rows)

    def sensor_readings(self, poses: np.ndarray, t: float | np.ndarray, local: np.ndarray,
                        ranges: np.ndarray, ray: np.ndarray, lidar_true: np.ndarray,
                        rows: np.ndarray, noise: np.ndarray, gas_noise: float,
                        out: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        """The thermal samples, gas and water readings of robots ``rows``, written into their
        rows of ``out`` (thermal (B, M, 3), gas (B,), water (B,), C-contiguous float64).

        Args:
            poses: (B, 3) true robot poses.
            t: time in s, one for all or (B,) per episode.
            local: (M + 1, 2) robot-frame thermal sample points, then the robot's own point.
            ranges: (M,) each sample's range; ray: (M,) its nearest LiDAR ray.
            lidar_true: (B, R) noiseless ranges: a sample beyond its ray's is occluded (NaN).
            rows: (k,) the robots (episode indices).
            noise: (k,) standard normals of the gas sensor; gas_noise: their std.

        The heat column is :meth:`evaluate_local`'s at the samples in sight, the gas and
        water depth :meth:`evaluate_local`'s at the robot's point.
        """
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        thermal, gas, water = out
        if poses.shape != (self.n, 3) or lidar_true.shape[0] != self.n:
            raise ValueError(f"poses must be ({self.n}, 3) and lidar_true ({self.n}, R)")
        if not _readings_kernel(self._heat, self._n_heat, self._plumes, self._n_plumes,
                                self._water.values, self._water.res, self._water.shape,
                                self._params, self.clock(t), poses, local, rows, ranges, ray,
                                lidar_true, noise, gas_noise, thermal, gas, water):
            raise ValueError(f"rows must be episode indices in [0, {self.n})")

    def evaluate(self, bidx: np.ndarray, points: np.ndarray, t: float | np.ndarray) -> np.ndarray:
        """Components at arbitrary (episode, point) pairs.

        Args:
            bidx: (N,) episode index of each point.
            points: (N, 2) world positions in m.
            t: time in s, one for all or (B,) per episode.

        Returns:
            (N, 5): the four :data:`HAZARD_COMPONENTS` in [0, 1], then the water depth in m.
        """
        bidx = np.ascontiguousarray(bidx, dtype=np.int64)
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        if bidx.shape[0] != points.shape[0]:
            raise ValueError(f"bidx has {bidx.shape[0]} entries but points has {points.shape[0]}")
        if bidx.size and (bidx.min() < 0 or bidx.max() >= self.n):
            raise ValueError(f"episode indices must be in [0, {self.n})")
        return self._kernel(bidx, points, t)

    def _batch(self, pos: np.ndarray, t: float | np.ndarray) -> np.ndarray:
        pos = np.ascontiguousarray(pos, dtype=np.float64)
        if pos.shape != (self.n, 2):
            raise ValueError(f"pos must have shape ({self.n}, 2), got {pos.shape}")
        return self._kernel(self._all, pos, t)

    def components(self, pos: np.ndarray, t: float | np.ndarray) -> dict[str, np.ndarray]:
        """Each component at the B robots' positions.

        Args:
            pos: (B, 2) positions in m, one per episode.
            t: time in s, one for all or (B,) per episode.

        Returns:
            ``{"heat", "gas", "water", "unstable"}`` -> (B,) in [0, 1].
        """
        out = self._batch(pos, t)
        return {name: out[:, k] for k, name in enumerate(HAZARD_COMPONENTS)}

    def cost(self, pos: np.ndarray, t: float | np.ndarray) -> np.ndarray:
        """Composite c_haz at the B robots' positions: (B, 2) -> (B,) in [0, 1]."""
        return composite(self._batch(pos, t)[:, :4])

    def cost_and_harm(self, pos: np.ndarray,
                      t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """c_haz and its harmful part (heat, gas, unstable: not water) at the B robots.

        Water slows the robot and makes its wheels slip (Sec. 7.1) and counts in c_haz, but it
        does not damage it: only the harmful part draws on the safety budget (ours).
        """
        pos = np.ascontiguousarray(pos, dtype=np.float64)
        if pos.shape != (self.n, 2):
            raise ValueError(f"pos must have shape ({self.n}, 2), got {pos.shape}")
        return _cost_harm_kernel(*self._sources(), self.clock(t), self._all, pos)

    def water_depth(self, pos: np.ndarray) -> np.ndarray:
        """Water depth in m at the B robots' positions: (B, 2) -> (B,)."""
        return self._batch(pos, 0.0)[:, 4]

    def components_at(self, b: int, points: np.ndarray,
                      t: float | np.ndarray) -> dict[str, np.ndarray]:
        """Each component at (N, 2) points of episode ``b`` -> dict of (N,)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out = self.evaluate(np.full(points.shape[0], b, dtype=np.int64), points, t)
        return {name: out[:, k] for k, name in enumerate(HAZARD_COMPONENTS)}

    def cost_at(self, b: int, points: np.ndarray, t: float | np.ndarray) -> np.ndarray:
        """Composite c_haz at (N, 2) points of episode ``b`` -> (N,) in [0, 1]."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out = self.evaluate(np.full(points.shape[0], b, dtype=np.int64), points, t)
        return composite(out[:, :4])


def composite(components: np.ndarray) -> np.ndarray:
    """Noisy-or of the component columns: (N, 4) in [0, 1] -> (N,) c_haz in [0, 1]."""
    keep = np.prod(1.0 - np.clip(components, 0.0, 1.0), axis=-1)
    return 1.0 - keep
