"""What the batched simulator hands the robot each control step.

The estimation stack (``ucmesl_cli.estimation``) sees only the sensor fields; the ``true_*``
fields are ground truth kept for metrics, descriptors and plots, never for the robot's belief.
Batch on axis 0 (B episodes); R LiDAR rays.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# Detector modalities (Sec. 4.4), used in SensorFrame.detections[:, DET_MODALITY].
MOD_THERMAL = 0
MOD_ACOUSTIC = 1
MOD_VISUAL = 2
MOD_CO2 = 3
MODALITY_NAMES = ("thermal", "acoustic", "visual", "co2")

# Columns of SensorFrame.detections.
DET_BATCH = 0       # episode index in the batch
DET_MODALITY = 1    # MOD_*
DET_RANGE = 2       # measured range in m
DET_BEARING = 3     # measured bearing in rad, robot frame
DET_CONFIDENCE = 4  # detector confidence in [0, 1]
DET_VICTIM = 5      # ground truth: victim index, or -1 for a false positive (metrics only)
DET_COLUMNS = 6


class LazyReading:
    """A sensor reading computed on first use from the frame's own state, then kept (for
    front ends the estimator consults only on some steps, e.g. place recognition at
    keyframes).

    With ``by_rows`` the reading is a (B, ...) array whose rows are independent and
    ``compute(rows=...)`` computes only the given rows (the others False or zero): a call
    with ``rows`` then computes just the rows not computed before, and the returned array
    is valid at every row asked for so far (the others stay False until asked for). A call
    without ``rows`` gives every row.
    """

    def __init__(self, compute: Callable[..., np.ndarray], *, by_rows: bool = False) -> None:
        self._compute: Callable[..., np.ndarray] | None = compute
        self._value: np.ndarray | None = None
        self._by_rows = by_rows
        self._done: np.ndarray | None = None
        """(B,) rows computed so far (``by_rows`` only, before every row is)."""

    def __call__(self, rows: np.ndarray | None = None) -> np.ndarray:
        if self._compute is None:
            return self._value  # type: ignore[return-value]
        if rows is None or not self._by_rows:
            if self._done is None:
                self._value = np.asarray(self._compute())
            else:
                rest = np.flatnonzero(~self._done)
                if rest.size:
                    part = np.asarray(self._compute(rows=rest))
                    self._value[rest] = part[rest]  # type: ignore[index]
            self._compute, self._done = None, None
            return self._value  # type: ignore[return-value]
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        if self._done is None:
            self._value = np.asarray(self._compute(rows=rows))
            self._done = np.zeros(self._value.shape[0], dtype=bool)
            self._done[rows] = True
        else:
            new = rows[~self._done[rows]]
            if new.size:
                part = np.asarray(self._compute(rows=new))
                self._value[new] = part[new]  # type: ignore[index]
                self._done[new] = True
        return self._value  # type: ignore[return-value]


@dataclass
class SensorFrame:
    """One control step of sensor output for B episodes."""

    t: np.ndarray
    """(B,) each episode's own time in s after this step (episodes of a batch may have
    started at different steps, ``BatchSim.reset_slots``)."""
    lidar_angles: np.ndarray
    """(R,) ray angles in rad relative to the heading."""
    lidar_ranges: np.ndarray
    """(B, R) measured ranges in m, clipped to max range; meaningless where missing."""
    lidar_missing: np.ndarray
    """(B, R) bool: ray dropped out (no return)."""
    lidar_max_range: np.ndarray
    """(B,) max range in m of each episode's LiDAR."""
    odom_delta: np.ndarray
    """(B, 3) wheel-odometry pose increment dx, dy, dtheta in the previous robot frame."""
    gyro: np.ndarray
    """(B,) IMU yaw rate in rad/s."""
    detections: np.ndarray
    """(N, DET_COLUMNS) victim detections of this step, all episodes."""
    thermal_points: np.ndarray
    """(B, M, 3) thermal hazard readings: robot-frame x, y, heat intensity in [0, 1]; NaN if unseen."""
    gas: np.ndarray
    """(B,) point gas reading at the robot in [0, 1]."""
    water: np.ndarray
    """(B,) water depth at the robot in m."""
    comms: np.ndarray
    """(B,) comms availability c_t in {0, 1}."""
    battery: np.ndarray
    """(B,) battery fraction b_t in [0, 1]."""
    collided: np.ndarray
    """(B,) bool: a new contact began during this step."""
    done: np.ndarray
    """(B,) bool: the episode has ended (time, early termination); stays True."""
    true_pose: np.ndarray
    """(B, 3) ground-truth pose."""
    true_hazard: np.ndarray
    """(B,) ground-truth c_haz(s_t) at the robot."""
    true_lidar: np.ndarray
    """(B, R) noiseless ranges (for tests and the reference benchmark)."""
    detector_decided: np.ndarray | None = None
    """(B,) bool: whether each episode's victim detectors made a decision this step: no
    detection of a deciding episode means that nothing was detected (negative evidence,
    Sec. 4.4). None: no decision."""
    landmark_visible: LazyReading | None = None
    """Called, (B, L) bool: the place-recognition front end sees landmark l of the episode's
    world (within ``slam.landmark_range`` and in line of sight from this frame's pose); L is
    the batch's largest landmark count. Computed on first call; called with ``rows``, it may
    trace only those episodes (see :class:`LazyReading`). None: no landmark seen."""
