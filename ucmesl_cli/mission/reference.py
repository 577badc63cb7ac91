"""Reference controllers: simple, fixed policies that probe what the simulated mission scores.

Each function returns a :data:`~ucmesl_cli.mission.episode.Policy` that reads only the skill
observation o_t and the mission state g_t (never the frame's ground truth), so a score it
earns is one a skill could earn too. They are the yardsticks of ``benchmarks/probe_mission.py``
and of the system tests:

* ``still_policy``: never moves.
* ``spin_policy``: turns in place at a fixed rate.
* ``driver_policy``: drives at a fixed speed and turns away from the nearer side of the LiDAR
  scan (o_t ``lidar_range`` sectors), slowing and turning on the spot near an obstacle.
* ``explorer_policy``: the driver, steering toward o_t's goal direction (the frontier / IG
  target of Sec. 5.4.4) whenever the way ahead is open.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli.features import R_MAX_NORM
from ucmesl_cli.layout import OBS_SLICES
from ucmesl_cli.sim.frame import SensorFrame

_SECTORS = OBS_SLICES["lidar_range"]
_GOAL = OBS_SLICES["goal"]


def still_policy():
    """A robot that stays put: (0, 0) every step."""
    def act(obs: np.ndarray, g: np.ndarray, frame: SensorFrame) -> np.ndarray:
        return np.zeros((obs.shape[0], 2))
    return act


def spin_policy(omega: float = 0.5):
    """A robot that turns in place at ``omega`` rad/s."""
    def act(obs: np.ndarray, g: np.ndarray, frame: SensorFrame) -> np.ndarray:
        return np.column_stack([np.zeros(obs.shape[0]), np.full(obs.shape[0], float(omega))])
    return act


def _thirds(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(B,) distances of the right, central and left thirds of the scan: each third's
    second-nearest sector, so that one spurious short return does not steer the robot."""
    rng = obs[:, _SECTORS] * R_MAX_NORM
    n, s = rng.shape
    thirds = np.sort(rng.reshape(n, 3, s // 3), axis=2)[:, :, 1]
    return thirds[:, 0], thirds[:, 1], thirds[:, 2]


def _avoid(obs: np.ndarray, speed: float, omega: float, near: float | np.ndarray,
           memory: dict, prefer: np.ndarray | None = None,
           flip_after: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed, turn rate and "way ahead is open" of the wall-avoiding driver.

    The sectors run right to left across the FOV; the driver turns away from the side whose
    near return is closer, and turns on the spot when the central third is within ``near``
    metres, keeping the direction it chose until the way is open again (so that it does not
    dither in a corner). Where ``prefer`` (B,) is not zero, a turn on the spot starts in its
    sign's direction instead. With ``flip_after``, a turn on the spot that has not opened the
    way after that many steps reverses (the safety layer's escape turn can hold a robot that
    turns toward an obstacle where it is).
    """
    d_right, d_centre, d_left = _thirds(obs)
    n = obs.shape[0]
    away = np.where(d_left < d_right, -omega, omega)
    blocked = d_centre < near
    side_close = np.minimum(d_left, d_right) < 0.5 * near
    last = memory.get("turn")
    if last is None or last.shape != (n,):
        last = np.zeros(n)
    start = away if prefer is None else np.where(prefer != 0, np.sign(prefer) * omega, away)
    turn = np.where(blocked & (last != 0), last, np.where(blocked, start, away))
    if flip_after:
        count = memory.get("count")
        count = np.where(blocked, (0 if count is None or count.shape != (n,) else count) + 1, 0)
        memory["count"] = count
        turn = np.where(blocked & (count % int(flip_after) == 0), -turn, turn)
    memory["turn"] = np.where(blocked, turn, 0.0)
    v = np.where(blocked, 0.0, speed)
    w = np.where(blocked | side_close, turn, 0.0)
    return v, w, ~blocked & ~side_close


def driver_policy(speed: float = 0.4, omega: float = 0.8, near: float = 1.0):
    """Drive at ``speed`` m/s; turn at ``omega`` away from the nearer side of the scan."""
    memory: dict = {}

    def act(obs: np.ndarray, g: np.ndarray, frame: SensorFrame) -> np.ndarray:
        v, w, _ = _avoid(obs, speed, omega, near, memory)
        return np.column_stack([v, w])
    return act


def explorer_policy(speed: float = 0.4, omega: float = 0.8, near: float = 1.0,
                    gain: float = 1.5, flip_after: int = 60, near_goal: float | None = None,
                    ahead: float = 0.45):
    """The driver, steering toward o_t's goal direction where the way ahead is open.

    The goal entries are (cos, sin) of the robot-frame bearing to the next waypoint of the
    path to the frontier / IG target (zero when there is none); while the way ahead is open
    the turn rate is ``gain`` times that bearing, capped at ``omega``, and the robot keeps
    moving, so a goal behind it is reached by an arc. When the way ahead is blocked it turns
    on the spot toward the goal's side (the way the path leaves) unless that side of the scan
    is the closer one and within ``near``, else away from the nearer side as the driver does;
    a turn that has not opened the way after ``flip_after`` steps reverses. With
    ``near_goal``, the way counts as blocked only within ``near_goal`` m while the goal is
    within ``ahead`` rad of the heading.
    """
    memory: dict = {}

    def act(obs: np.ndarray, g: np.ndarray, frame: SensorFrame) -> np.ndarray:
        goal = obs[:, _GOAL]
        has_goal = np.hypot(goal[:, 0], goal[:, 1]) > 0.5
        bearing = np.arctan2(goal[:, 1], goal[:, 0])
        d_right, _, d_left = _thirds(obs)
        goal_side = np.where(bearing > 0, d_left, d_right)
        other = np.where(bearing > 0, d_right, d_left)
        open_side = (goal_side >= near) | (goal_side >= other)
        reach = (near if near_goal is None
                 else np.where(has_goal & (np.abs(bearing) < ahead), near_goal, near))
        v, w, free = _avoid(obs, speed, omega, reach, memory,
                            prefer=np.where(has_goal & open_side, bearing, 0.0),
                            flip_after=flip_after)
        steer = np.clip(gain * bearing, -omega, omega)
        w = np.where(free & has_goal, steer, w)
        return np.column_stack([v, w])
    return act


REFERENCE_POLICIES = {"still": still_policy, "spin": spin_policy, "driver": driver_policy,
                      "explorer": explorer_policy}
"""Name -> factory of each reference controller's policy (controller kinds of
``mission/controllers.py``, ``spec.params`` its keyword arguments)."""
