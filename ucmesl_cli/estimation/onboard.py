"""The robot's onboard estimation for B episodes: SLAM, maps, o_t and g_t (Alg. 2 lines 5-10).

``OnboardEstimator`` turns each :class:`~ucmesl_cli.sim.frame.SensorFrame` into the robot's
belief: a gtsam pose graph (Sec. 4.3), occupancy and semantic maps integrated at the
*estimated* pose (Sec. 4.1-4.2), victim likelihood and confirmations (Sec. 4.4, 5.2.2), the
hazard map (Sec. 4.5), and from those the skill observation o_t and mission state g_t.

The estimator never sees the simulator. It reads the :class:`SensorFrame` each step and, per
episode, an :class:`EpisodeSpec`: the mission knowledge a deployed robot is given (map
extent, start pose, its sensors' configuration) plus one :class:`MissionPrior` bundling the
stand-ins for pipelines the simulator does not run (the semantic detector's true class, the
landmark positions that place recognition would match, the free space that defines which
cells H_global averages over). Each such input is turned into a noisy measurement inside
the estimation module. Scoring against ground truth (coverage of the true free space,
victim matching) is the Mission's business.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ucmesl_cli import seeds
from ucmesl_cli._jit import njit
from ucmesl_cli.config import Config
from ucmesl_cli.estimation.goalpath import GoalPlanner
from ucmesl_cli.estimation.hazard_map import HazardMap
from ucmesl_cli.estimation.infogain import direction_to, information_gain
from ucmesl_cli.estimation.occupancy import OccupancyGrid
from ucmesl_cli.estimation.semantic import SEM_FACTOR, SemanticMap, confusion_matrix, semantic_truth
from ucmesl_cli.estimation.slam import SCAN_NOISE_REF, PoseGraphSlam
from ucmesl_cli.estimation.victims import (
    VictimConfirmation,
    VictimLikelihood,
    detection_positions,
)
from ucmesl_cli.features import (
    assemble_features,
    blank_groups,
    window_median,
    window_median_capped,
)
from ucmesl_cli.sim.detectors import THERMAL_FOV, VISUAL_FOV, co2_range
from ucmesl_cli.sim.frame import (
    DET_BATCH,
    MOD_ACOUSTIC,
    MOD_CO2,
    MOD_THERMAL,
    MOD_VISUAL,
    SensorFrame,
)
from ucmesl_cli.sim.world import World
from ucmesl_cli.streams import RowStreams, as_episode_seeds

_NO_ROWS = np.zeros(0, dtype=np.bool_)
COMPONENTS = ("slam", "occupancy", "semantic", "victims", "hazard_map", "features")


CLEARANCE_WINDOW = 9
"""Rays in the median window of :meth:`OnboardEstimator.clearance` (ours: 9 deg)."""
OBSERVABLE_MARGIN = 0.5
"""Cells within this many metres of reachable free space count in H_global (ours): the walls
and obstacle faces the robot can see, not the rock behind them."""


def observable_cells(free_mask: np.ndarray, res: float,
                     margin: float = OBSERVABLE_MARGIN) -> np.ndarray:
    """(ny, nx) bool: reachable free cells and those within ``margin`` of them."""
    return ndimage.distance_transform_edt(~free_mask) * res <= margin


def footprint_distance(angles: np.ndarray, length: float, width: float) -> np.ndarray:
    """(R,) distance from the robot centre to its rectangular footprint's edge along each ray."""
    c = np.abs(np.cos(angles))
    s = np.abs(np.sin(angles))
    with np.errstate(divide="ignore"):
        return np.minimum(np.where(c > 0, (length / 2) / c, np.inf),
                          np.where(s > 0, (width / 2) / s, np.inf))


@dataclass(frozen=True)
class MissionPrior:
    """Stand-ins for perception pipelines the simulator does not run, for one episode.

    A real robot would get these from its own front ends (a semantic segmenter, a place
    recogniser, a traversability analysis); here they come from the world and are only ever
    read through noisy measurement models (``docs/deviations.md``).
    """

    semantic_truth: np.ndarray
    """(ny, nx) int8 true class raster at the semantic resolution (the segmenter's input)."""
    landmarks: np.ndarray
    """(L, 2) landmark positions in m (what place recognition would match against)."""
    observable: np.ndarray
    """(ny, nx) bool occupancy cells H_global averages over (free space and its faces)."""


@dataclass(frozen=True)
class EpisodeSpec:
    """What the robot is told about one episode before it starts."""

    size: tuple[float, float]
    """Map extent (W, H) in m (the search area the mission is given)."""
    start_pose: np.ndarray
    """(3,) start pose x, y, theta (where the robot is deployed)."""
    grid_shape: tuple[int, int]
    """(ny, nx) occupancy grid of the map extent."""
    lidar_max_range: float
    """The LiDAR's rated range in m."""
    lidar_noise: float
    """The LiDAR range noise sigma in m the robot is configured with."""
    fp_scale: float
    """Factor on the detectors' nominal false-positive rates the robot is configured with."""
    drift: str
    """The odometry drift model (``"moderate"`` or ``"high"``) of the platform."""
    prior: MissionPrior
    """Stand-ins for the pipelines we do not simulate."""

    @classmethod
    def from_world(cls, cfg: Config, world: World, *, lidar_max_range: float,
                   lidar_noise: float, fp_scale: float, drift: str) -> EpisodeSpec:
        """The spec of an episode in ``world`` with the given sensor configuration."""
        return cls(size=(float(world.size[0]), float(world.size[1])),
                   start_pose=np.asarray(world.start_pose, dtype=np.float64).copy(),
                   grid_shape=tuple(int(v) for v in world.free_mask.shape),
                   lidar_max_range=float(lidar_max_range), lidar_noise=float(lidar_noise),
                   fp_scale=float(fp_scale), drift=str(drift),
                   prior=mission_prior(world, float(cfg.maps.resolution)))


_PRIORS: OrderedDict[tuple[int, float], tuple[World, MissionPrior]] = OrderedDict()
PRIORS_KEPT = 8
"""The mission priors of this many worlds are kept (ours: an evolution chunk runs each of
its few scenarios' worlds many times)."""


def mission_prior(world: World, res: float) -> MissionPrior:
    """The :class:`MissionPrior` of ``world`` at occupancy resolution ``res``, computed once
    per world object and kept for the last ``PRIORS_KEPT`` worlds (read-only arrays; a world
    is not changed once generated)."""
    key = (id(world), res)
    got = _PRIORS.get(key)
    if got is not None and got[0] is world:
        _PRIORS.move_to_end(key)
        return got[1]
    prior = MissionPrior(semantic_truth=semantic_truth(world, res * SEM_FACTOR),
                         landmarks=np.asarray(world.landmarks, dtype=np.float64),
                         observable=observable_cells(world.free_mask, res))
    for a in (prior.semantic_truth, prior.observable):
        a.flags.writeable = False
    _PRIORS[key] = (world, prior)
    _PRIORS.move_to_end(key)
    while len(_PRIORS) > PRIORS_KEPT:
        _PRIORS.popitem(last=False)
    return prior


def episode_specs(cfg: Config, worlds: Sequence[World], sensing) -> list[EpisodeSpec]:
    """One :class:`EpisodeSpec` per world, with the sensor configuration of ``sensing``
    (a :class:`~ucmesl_cli.sim.batch.Sensing` with one row per world)."""
    return [EpisodeSpec.from_world(cfg, w, lidar_max_range=float(sensing.max_range[i]),
                                   lidar_noise=float(sensing.noise[i]),
                                   fp_scale=float(sensing.fp_scale[i]),
                                   drift=str(sensing.drift[i]))
            for i, w in enumerate(worlds)]


def missing_fraction(missing: np.ndarray) -> np.ndarray:
    """(B,) the fraction of each row's rays that are missing: ``missing.mean(axis=1)``, the
    same floats (a count of ones is exact in any order), without numpy's bool -> float64 cast
    of the whole (B, R) scan."""
    missing = np.ascontiguousarray(missing, dtype=np.bool_)
    out = np.empty(missing.shape[0])
    _missing_fraction(missing, out)
    return out


@njit(cache=True, inline="always")
def _row_missing_fraction(missing, b):  # pragma: no cover
    """``missing[b].mean()``: a count of ones is exact in any order (NaN for no rays)."""
    r = missing.shape[1]
    k = 0
    for j in range(r):
        k += missing[b, j]
    return np.float64(k) / np.float64(r) if r else np.nan


@njit(cache=True)
def _missing_fraction(missing, out):  # pragma: no cover
    for b in range(missing.shape[0]):
        out[b] = _row_missing_fraction(missing, b)


@njit(cache=True)
def _push_history(v_hist, w_hist, odom, dt, gyro, active, slot_steps):  # pragma: no cover
    """For each active row: the speed and yaw-rate histories [t, t-1, t-2] shift by one
    with the odometry speed ``hypot(odom[b, 0], odom[b, 1]) / dt`` and ``gyro`` in front,
    and the row's step count goes up by one."""
    for b in range(v_hist.shape[0]):
        if not active[b]:
            continue
        v_hist[b, 2] = v_hist[b, 1]
        v_hist[b, 1] = v_hist[b, 0]
        v_hist[b, 0] = np.hypot(odom[b, 0], odom[b, 1]) / dt
        w_hist[b, 2] = w_hist[b, 1]
        w_hist[b, 1] = w_hist[b, 0]
        w_hist[b, 0] = gyro[b]
        slot_steps[b] += 1


@njit(cache=True)
def _update_masks(missing, lidar_noise, slot_steps, last_water, water, active, decided,
                  map_every, quality, water_before, mapping, negative,
                  touched):  # pragma: no cover
    """The per-row inputs of one estimator update, in one pass (``decided`` empty: none).

    quality: ``scan_quality(missing.mean(axis=1), lidar_noise)``, the same floats;
    water_before: the water read before this step (``last_water`` once the episode has
    stepped, else ``water``), then ``last_water`` takes ``water`` where active; mapping:
    active rows on the map cadence; negative: active rows whose detectors decided; touched
    |= active. Returns whether any row maps and any decided."""
    has_decided = decided.shape[0] > 0
    any_map = any_neg = False
    for b in range(missing.shape[0]):
        mf = _row_missing_fraction(missing, b)
        quality[b] = (1.0 - mf) / (1.0 + lidar_noise[b] / SCAN_NOISE_REF)
        water_before[b] = last_water[b] if slot_steps[b] > 0 else water[b]
        a = active[b]
        if a:
            last_water[b] = water[b]
            touched[b] = True
        mapping[b] = a and slot_steps[b] % map_every == 0
        negative[b] = a and has_decided and decided[b]
        any_map |= mapping[b]
        any_neg |= negative[b]
    return any_map, any_neg


@njit(cache=True)
def _stale_rows(changed, touched, est, local_pose, rows):  # pragma: no cover
    """Of the rows whose maps ``changed``, those whose position moved from ``local_pose``
    (``!=``, so NaN counts as moved) or whose maps were ``touched``, into ``rows``; returns
    their count. Their local pose takes the position; the changed rows' flags are cleared."""
    k = 0
    for b in range(touched.shape[0]):
        if not changed[b]:
            continue
        changed[b] = False
        x, y = est[b, 0], est[b, 1]
        if touched[b] or x != local_pose[b, 0] or y != local_pose[b, 1]:
            rows[k] = b
            k += 1
            local_pose[b, 0] = x
            local_pose[b, 1] = y
        touched[b] = False
    return k


@njit(cache=True)
def _copy_rows(rows, ig, cand, ig_out, cand_out):  # pragma: no cover
    """``ig_out[rows], cand_out[rows] = ig[rows], cand[rows]`` for the (B,) bool ``rows``."""
    for b in range(rows.shape[0]):
        if rows[b]:
            for k in range(ig.shape[1]):
                ig_out[b, k] = ig[b, k]
                cand_out[b, k, 0] = cand[b, k, 0]
                cand_out[b, k, 1] = cand[b, k, 1]


@njit(cache=True)
def _target_rows(targets):  # pragma: no cover
    """(k,) the rows of ``targets`` (B, L, 2) with a target whose x is not NaN:
    ``np.flatnonzero(~np.isnan(targets[..., 0]).all(axis=1))``."""
    rows = np.empty(targets.shape[0], dtype=np.int64)
    k = 0
    for b in range(targets.shape[0]):
        for j in range(targets.shape[1]):
            if targets[b, j, 0] == targets[b, j, 0]:
                rows[k] = b
                k += 1
                break
    return rows[:k]


@njit(cache=True)
def _clearance(ranges, offset, out):  # pragma: no cover
    """out[b] = ``(ranges[b] - offset).min()``: numpy's minimum, NaN winning (the first
    NaN of the row is returned)."""
    for b in range(ranges.shape[0]):
        m = np.inf
        for j in range(ranges.shape[1]):
            d = ranges[b, j] - offset[j]
            if d != d:
                m = d
                break
            if d < m:
                m = d
        out[b] = m if ranges.shape[1] else np.nan


@njit(cache=True)
def _goal_angles(g, atan, heading, due, goal_angle):  # pragma: no cover
    """For the due rows: ``atan + heading`` where the goal vector ``g`` is not zero
    (``hypot(g) > 0``), else NaN, into ``goal_angle``."""
    for b in range(g.shape[0]):
        if due[b]:
            goal_angle[b] = (atan[b] + heading[b] if np.hypot(g[b, 0], g[b, 1]) > 0
                             else np.nan)


@njit(cache=True)
def _cadence(h_global, h_search, done, slot_steps, ig_every, map_every, search, wanted,
             due):  # pragma: no cover
    """Per row: search mode (H_global >= h_search), an IG refresh wanted (searching, not
    done, on the IG cadence of its own step count) and a goal update due (not done, on the
    map cadence); returns whether any refresh is wanted and any update due."""
    any_wanted = any_due = False
    for b in range(h_global.shape[0]):
        k = slot_steps[b] - 1
        s = h_global[b] >= h_search
        search[b] = s
        wanted[b] = s and not done[b] and k % ig_every == 0
        due[b] = not done[b] and k % map_every == 0
        any_wanted |= wanted[b]
        any_due |= due[b]
    return any_wanted, any_due


@njit(cache=True)
def _replan_rows(done, slot_steps, every, out):  # pragma: no cover
    """Per row: a new goal path due (not done, on the IG cadence of its own step count);
    returns whether any is."""
    found = False
    for b in range(done.shape[0]):
        out[b] = not done[b] and (slot_steps[b] - 1) % every == 0
        found |= out[b]
    return found


class OnboardEstimator:
    """Everything the robot knows, for B episodes.

    Args:
        cfg: resolved config.
        specs: one :class:`EpisodeSpec` per episode.
        angles: (R,) LiDAR ray angles in rad, robot frame.
        seed: the episodes' seeds, (B,) (or one run seed, as for ``BatchSim``); each
            episode's estimation noise (scan matching, semantic labels) is its own stream.
        blank: ablation groups to zero in o_t and g_t (``layout.OBS_GROUPS``).
    """

    def __init__(self, cfg: Config, specs: Sequence[EpisodeSpec], angles: np.ndarray, *,
                 seed: int | np.ndarray, blank: Sequence[str] = ()) -> None:
        specs = list(specs)
        if not specs:
            raise ValueError("OnboardEstimator needs at least one episode")
        self.cfg = cfg
        self.n = n = len(specs)
        self.specs = specs
        self.blank = tuple(blank)
        self.angles = np.asarray(angles, dtype=np.float64)
        self.rng = RowStreams(as_episode_seeds(seed, n), seeds.ESTIMATOR)
        self.timings = dict.fromkeys(COMPONENTS, 0.0)
        self._configure(specs)
        starts = np.array([sp.start_pose for sp in specs])
        self.slam = PoseGraphSlam(n, cfg.slam, starts, self.rng, odometry=cfg.odometry,
                                  drift=[sp.drift for sp in specs],
                                  landmarks=[sp.prior.landmarks for sp in specs])
        shapes = [sp.grid_shape for sp in specs]
        self.occ = OccupancyGrid(n, shapes, cfg.maps,
                                 observable=[sp.prior.observable for sp in specs])
        self.sem = SemanticMap(n, shapes, cfg.maps,
                               truths=[sp.prior.semantic_truth for sp in specs],
                               vision_range=cfg.detectors.visual_range)
        sizes = np.array([sp.size for sp in specs])
        self.victims = VictimLikelihood(n, sizes, cfg)
        self.confirm = VictimConfirmation(n, cfg.quality)
        det = cfg.detectors
        # What each modality would have seen had a victim been there: range and FOV.
        # (the acoustic sensor hears through walls at ``acoustic_occluded`` of its rate).
        self._footprints = ((MOD_THERMAL, det.thermal_range, THERMAL_FOV, 0.0),
                            (MOD_ACOUSTIC, det.acoustic_range, 2 * np.pi,
                             det.acoustic_occluded),
                            (MOD_VISUAL, det.visual_range, VISUAL_FOV, 0.0),
                            (MOD_CO2, co2_range(det), 2 * np.pi, 0.0))
        self.hazmap = HazardMap(n, sizes, cfg)
        self.confirmed: list[tuple[int, float, float, float]] = []
        self.est_pose = starts.copy()
        self.v_hist = np.zeros((n, 3))
        self.w_hist = np.zeros((n, 3))
        self.steps = 0
        self.slot_steps = np.zeros(n, dtype=np.int64)
        """(B,) updates of each episode since it started (maps update on its own cadence)."""
        self._clearance_offset = footprint_distance(self.angles, cfg.robot.length,
                                                    cfg.robot.width)
        self._goal_angle = np.full(n, np.nan)
        self._ig: tuple[np.ndarray, np.ndarray] | None = None
        self.goal_planner = GoalPlanner(n, cfg.maps.resolution)
        # Map-derived features change only when the episode's maps do: they are recomputed
        # then, row by row, so an episode gets them at the steps it would alone.
        self._maps_changed = np.ones(n, dtype=bool)
        """(B,) rows whose maps changed this step (mapped, decided, detected or reset)."""
        self._local_pose = np.full((n, 2), np.nan)
        """(B, 2) the position h_local and the victim statistics were last computed at."""
        self._local_touched = np.ones(n, dtype=bool)
        """(B,) rows whose maps may have changed since then (active, detecting or reset)."""
        self._victim_stats = np.zeros((n, 4))
        self.h_local = np.ones(n)
        self.hazard = np.zeros(n)
        self._last_water = np.zeros(n)
        self._integrated = np.ones(n, dtype=bool)
        """(B,) the rows the last update integrated (the others' per-row features stand)."""
        self._patch: np.ndarray | None = None

    def _configure(self, specs: Sequence[EpisodeSpec], rows: np.ndarray | None = None) -> None:
        """The per-episode sensor configuration of ``specs`` (all rows, or ``rows``)."""
        cfg = self.cfg
        noise = np.array([sp.lidar_noise for sp in specs], dtype=np.float64)
        max_range = np.array([sp.lidar_max_range for sp in specs], dtype=np.float64)
        fp = np.array([sp.fp_scale for sp in specs], dtype=np.float64)
        level_fp = fp * cfg.degradation.level(cfg.degradation.reference_level).victim_fp_rate
        confusion = np.stack([confusion_matrix(float(f)) for f in level_fp])
        if rows is None:
            self.lidar_noise, self.max_range, self.fp_scale = noise, max_range, fp
            self.confusion = confusion
        else:
            self.lidar_noise[rows], self.max_range[rows], self.fp_scale[rows] = (
                noise, max_range, fp)
            self.confusion[rows] = confusion

    def reset_slots(self, rows: Sequence[int] | np.ndarray, specs: Sequence[EpisodeSpec],
                    episode_seeds: np.ndarray, frame: SensorFrame | None = None) -> None:
        """Start new episodes in ``rows`` (one spec and seed per row): empty pose graphs,
        maps, victim and hazard beliefs, histories and caches, fresh noise streams; the other
        rows are untouched.

        With ``frame`` (whose ``rows`` are the new episodes' t = 0 readings, as
        ``BatchSim.reset_slots`` returns), it is integrated for those rows at once
        (:meth:`start_slots`).
        """
        idx = np.asarray(rows, dtype=np.int64).reshape(-1)
        specs = list(specs)
        if idx.size != len(specs):
            raise ValueError(f"got {len(specs)} specs for {idx.size} rows")
        if idx.size == 0:
            return
        for b, sp in zip(idx.tolist(), specs, strict=True):
            self.specs[b] = sp
        self.rng.seed_rows(idx, as_episode_seeds(episode_seeds, idx.size))
        self._configure(specs, idx)
        starts = np.array([sp.start_pose for sp in specs])
        self.slam.reset_rows(idx, starts, [sp.drift for sp in specs],
                             [sp.prior.landmarks for sp in specs], odometry=self.cfg.odometry)
        for b, sp in zip(idx.tolist(), specs, strict=True):
            self.occ.reset(b, shape=sp.grid_shape)
            self.occ.set_observable(b, sp.prior.observable)
            self.sem.reset(b, shape=sp.grid_shape, truth=sp.prior.semantic_truth)
        sizes = np.array([sp.size for sp in specs])
        self.victims.reset_rows(idx, sizes)
        self.confirm.reset_rows(idx)
        self.hazmap.reset_rows(idx, sizes)
        gone = set(idx.tolist())
        self.confirmed = [c for c in self.confirmed if c[0] not in gone]
        self.est_pose[idx] = starts
        self.v_hist[idx] = 0.0
        self.w_hist[idx] = 0.0
        self.slot_steps[idx] = 0
        self._goal_angle[idx] = np.nan
        if self._ig is not None:
            # No viewpoint of the old world is a goal; the next IG refresh scores the new one.
            self._ig[0][idx] = -np.inf
        self.goal_planner.reset(idx)
        self._victim_stats[idx] = 0.0
        self.h_local[idx] = 1.0
        self.hazard[idx] = 0.0
        self._last_water[idx] = 0.0
        self._local_touched[idx] = True
        self._maps_changed[idx] = True
        if frame is not None:
            fresh = np.zeros(self.n, dtype=bool)
            fresh[idx] = True
            self.start_slots(frame, fresh)

    def start_slots(self, frame: SensorFrame, fresh: np.ndarray) -> None:
        """Integrate the t = 0 frame of the episodes just started in the ``fresh`` (B,) rows
        (as :meth:`update` does with the first frame of a batch); it is not a time step for
        the other rows."""
        self._update(frame, np.asarray(fresh, dtype=bool), advance=False)

    # ------------------------------------------------------------------ update
    def _landmarks_seen(self, frame: SensorFrame):
        """The frame's landmark sightings for SLAM, read only when it asks (keyframes):
        a callable giving (B, L) padded to the SLAM's landmark count, or None."""
        seen = frame.landmark_visible
        if seen is None:
            return None

        def visible(targets: np.ndarray) -> np.ndarray:
            width = self.slam.landmarks.shape[1]
            # Only the episodes with a target to look at (the others are NaN padding) are
            # traced; SLAM reads no other row.
            got = seen(_target_rows(np.ascontiguousarray(targets, dtype=np.float64)))
            if got.shape == (self.n, width) and got.dtype == np.bool_:
                return got  # SLAM only reads it
            out = np.zeros((self.n, width), dtype=bool)
            k = min(width, got.shape[1])
            out[:, :k] = got[:, :k]
            return out
        return visible

    def update(self, frame: SensorFrame, active: np.ndarray) -> None:
        """Feed one SensorFrame (Alg. 2 lines 5-9) for the episodes still ``active``."""
        self._update(frame, np.asarray(active, dtype=bool), advance=True)

    def _update(self, frame: SensorFrame, active: np.ndarray, *, advance: bool) -> None:
        cfg, t = self.cfg, self.timings
        t0 = time.perf_counter()
        self._integrated = active.copy()
        n = self.n
        quality, water_before = np.empty(n), np.empty(n)
        mapping, negative = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        decided = frame.detector_decided
        # The odometry of this step slipped in the water read before it (Sec. 7.1); the
        # active rows' maps may change (their local features are recomputed).
        any_map, any_neg = _update_masks(
            np.ascontiguousarray(frame.lidar_missing, dtype=np.bool_), self.lidar_noise,
            self.slot_steps, self._last_water, np.asarray(frame.water, dtype=np.float64),
            active, _NO_ROWS if decided is None else np.asarray(decided, dtype=np.bool_),
            cfg.maps.map_update_every, quality, water_before, mapping, negative,
            self._local_touched)
        est, _ = self.slam.step(frame.odom_delta, frame.gyro, cfg.episode.dt, quality,
                                frame.true_pose, landmark_visible=self._landmarks_seen(frame),
                                active=active, water=water_before, covariance=False)
        self.est_pose = est
        t1 = time.perf_counter()
        if any_map:
            self.occ.integrate(est, frame.lidar_angles, frame.lidar_ranges, frame.lidar_missing,
                               frame.lidar_max_range, mapping, ray_stride=cfg.maps.ray_stride)
            t2 = time.perf_counter()
            self.sem.observe(est, self.occ, self.confusion, self.rng, mapping,
                             true_poses=frame.true_pose)
            self._maps_changed |= mapping
        else:
            t2 = time.perf_counter()
        t3 = time.perf_counter()
        if any_neg:
            self._negative_evidence(est, frame, negative)
        if len(frame.detections):
            self._local_touched[frame.detections[:, DET_BATCH].astype(np.int64)] = True
            pos = detection_positions(est, np.asarray(frame.detections, dtype=np.float64))
            self.victims.update(est, frame.detections, self.fp_scale,
                                pos_var=self.slam.trace_pp() / 2.0, positions=pos)
            new = self.confirm.update(est, frame.detections, frame.t, positions=pos)
            for b, x, y, _ in new:
                self.victims.suppress(b, x, y, cfg.quality.confirm_radius)
            self.confirmed += new
            self._maps_changed[frame.detections[:, DET_BATCH].astype(np.int64)] = True
        t4 = time.perf_counter()
        self.hazmap.update(est, frame.thermal_points, frame.gas, frame.water, frame.t, active)
        if self._maps_changed.any():
            # Map-rate quantities that do not depend on the heading (Sec. 4.2, 4.4), for
            # every row whose maps changed this step and whose position or maps may have
            # changed since they were computed; the others' would come out the same.
            rows = np.empty(n, dtype=np.int64)
            k = _stale_rows(self._maps_changed, self._local_touched, est, self._local_pose,
                            rows)
            if k == n:
                self.h_local = self.occ.entropy_local(est, cfg.maps.local_radius)
                self._victim_stats = self.victims.local_stats(est)
            elif k:
                rows = rows[:k]
                self.h_local = self.occ.entropy_local(est, cfg.maps.local_radius, rows=rows,
                                                      out=self.h_local.copy())
                self.victims.local_stats(est, rows=rows, out=self._victim_stats)
        t5 = time.perf_counter()
        # Odometry-derived speeds for the o_t history (Sec. 5.1).
        _push_history(self.v_hist, self.w_hist,
                      np.ascontiguousarray(frame.odom_delta, dtype=np.float64),
                      float(cfg.episode.dt), np.asarray(frame.gyro, dtype=np.float64),
                      active, self.slot_steps)
        if advance:
            self.steps += 1
        t["slam"] += t1 - t0
        t["occupancy"] += t2 - t1
        t["semantic"] += t3 - t2
        t["victims"] += t4 - t3
        t["hazard_map"] += t5 - t4

    def _negative_evidence(self, est: np.ndarray, frame: SensorFrame,
                           active: np.ndarray) -> None:
        """A modality that decided and detected nothing lowers v_i in its footprint (Sec. 4.4),
        where the de-noised scan shows that it could have seen (the acoustic sensor, which hears
        through walls at ``acoustic_occluded`` of its rate, at that rate behind them)."""
        # Only the rows that decided read their scan, capped at the rated range (the others'
        # read the cap: they are not read).
        ranges = window_median_capped(frame.lidar_ranges, frame.lidar_missing,
                                      CLEARANCE_WINDOW, active,
                                      np.asarray(frame.lidar_max_range, dtype=np.float64))
        # A modality that detected something in an episode this step gives it no footprint;
        # one pass over the cells for the four modalities, in this order.
        self.victims.observe_empty_decided(est, active, frame.detections, self._footprints,
                                           self.fp_scale, scan=(frame.lidar_angles, ranges))
        self._maps_changed |= active

    # ------------------------------------------------------------------ features
    def filtered_ranges(self, frame: SensorFrame, rows: np.ndarray | None = None,
                        out: np.ndarray | None = None) -> np.ndarray:
        """(B, R) each ray's range replaced by the median over it and its neighbours.

        ``CLEARANCE_WINDOW`` rays, 1 deg apart (edge rays repeat the edge): an obstacle must
        show on most rays of a few-degree window, so that spurious short returns (dust,
        droplets; ``sim.lidar_noise``) and range noise cannot stop the robot or count as near
        misses, while any obstacle wider than a few centimetres still does. A missing ray sees
        nothing (inf).

        With ``rows`` (indices) only those rows are filtered, into ``out`` (B, R), whose
        other rows are kept.
        """
        return window_median(frame.lidar_ranges, frame.lidar_missing, CLEARANCE_WINDOW,
                             rows=rows, out=out)

    def clearance(self, frame: SensorFrame, filtered: np.ndarray | None = None) -> np.ndarray:
        """(B,) LiDAR clearance from the footprint over the whole scan (App. A.3 near misses):
        the least of :meth:`filtered_ranges` (or ``filtered``, already computed for ``frame``)
        minus the footprint distance along each ray."""
        r = self.filtered_ranges(frame) if filtered is None else filtered
        out = np.empty(r.shape[0])
        _clearance(np.ascontiguousarray(r, dtype=np.float64), self._clearance_offset, out)
        return out

    def _goal(self, h_global: np.ndarray, done: np.ndarray) -> np.ndarray:
        """(B,) world-frame goal heading (Sec. 5.1, 5.4.4), re-aimed at map updates; NaN
        where there is none.

        On the IG cadence the IG scores and the grid path to the goal (``GoalPlanner``) are
        refreshed; at every map update the heading is re-aimed at the path's look-ahead
        waypoint from the current estimate. Each episode keeps its own cadence (its own step
        count), so a slot that started later than the others refreshes exactly as a batch of
        its own would."""
        cfg, est = self.cfg, self.est_pose
        # Only episodes in search mode aim at the IG argmax (Sec. 5.4.4). A finished
        # episode's step count stands still: it would be due at every step.
        n = self.n
        search, wanted, due = (np.empty(n, dtype=bool), np.empty(n, dtype=bool),
                               np.empty(n, dtype=bool))
        any_wanted, any_due = _cadence(h_global, cfg.selector.h_search,
                                       np.asarray(done, dtype=np.bool_), self.slot_steps,
                                       cfg.maps.infogain_every, cfg.maps.map_update_every,
                                       search, wanted, due)
        if self._ig is None:
            self._ig = information_gain(self.occ, est, self.max_range, active=search & ~done)
        elif any_wanted:
            ig, cand = information_gain(self.occ, est, self.max_range, active=wanted)
            _copy_rows(wanted, ig, cand, self._ig[0], self._ig[1])
        replan = np.empty(n, dtype=bool)
        if _replan_rows(np.asarray(done, dtype=np.bool_), self.slot_steps,
                        cfg.maps.infogain_every, replan):
            self.goal_planner.plan(self.occ, est, replan, search, self._ig[0], self._ig[1])
        if any_due:
            waypoints, found = self.goal_planner.aim(self.occ, est, due)
            g = direction_to(est, waypoints, found)
            _goal_angles(g, np.arctan2(g[:, 1], g[:, 0]), np.ascontiguousarray(est[:, 2]), due,
                         self._goal_angle)
        return self._goal_angle

    def features(self, frame: SensorFrame) -> tuple[np.ndarray, np.ndarray]:
        """o_t (B, OBS_DIM) and g_t (B, 8) from the current belief (Alg. 2 line 10).

        The local hazard h_t and the semantic patch are recomputed for the rows the last
        update integrated; a finished episode's (its pose and maps stand still) are kept."""
        cfg = self.cfg
        t0 = time.perf_counter()
        est = self.est_pose
        h_global = self.occ.entropy_global()
        h_sem = self.sem.entropy_global()
        trace = self.slam.trace_pp()
        rows = (None if self._patch is None or self._integrated.all()
                else np.flatnonzero(self._integrated))
        # A new h_t array: the mission keeps the previous step's.
        self.hazard = self.hazmap.local_hazard(
            est[:, :2], rows=rows, out=None if rows is None else self.hazard.copy())
        if rows is None:
            self._patch = self.sem.patch(est)
        else:
            self.sem.patch(est, rows=rows, out=self._patch)
        # v_max, the local mean of v_i and the robot-frame bearing to its peak (Sec. 5.1).
        stats = self._victim_stats
        goal_angle = self._goal(h_global, frame.done)
        obs, g = assemble_features(
            ranges=frame.lidar_ranges, missing=frame.lidar_missing, v_hist=self.v_hist,
            w_hist=self.w_hist, v_max_robot=cfg.robot.v_max, omega_max=cfg.robot.omega_max,
            semantic_patch=self._patch, h_local=self.h_local, h_global=h_global,
            trace=trace, h_sem=h_sem, victim_stats=stats,
            victim_bearing=(np.arctan2(stats[:, 3] - est[:, 1], stats[:, 2] - est[:, 0])
                            - est[:, 2]),
            victim_flat=self.victims.prior * (1 + 1e-9), goal_angle=goal_angle,
            goal_rel=goal_angle - est[:, 2], v_approach=cfg.selector.v_approach,
            battery=frame.battery, comms=frame.comms, hazard=self.hazard)
        if self.blank:
            blank_groups(obs, g, self.blank)
        self.timings["features"] += time.perf_counter() - t0
        return obs, g
