"""Frontier exploration + PID: the classical baseline of Sec. 7.4 (Table 1, "Frontier+PID").

Per episode, on the robot's own belief (``mission.belief``: estimated pose and occupancy
grid) and its latest LiDAR scan, never the world's ground truth:

1. **Goal selection** (greedy nearest frontier, [12]): frontier cells of the occupancy grid
   (:mod:`ucmesl_cli.baselines.frontiers`), the nearest by path length from the estimated
   pose on the inflated grid. The robot commits to that frontier until it is explored (no
   frontier cell left near it), reached, or found unreachable; a frontier that could not be
   reached (no path to it any more, or no progress along the path for ``stall_time``) or
   that stayed a frontier after the robot reached and faced it is blacklisted.
2. **Path planning**: Dijkstra on the belief grid inflated by the robot's half width plus a
   margin, with a soft cost near obstacles; the path is replanned every ``replan_every``
   control steps of the episode's own clock (so in any slot and batch as alone), at once
   when the map shows an obstacle on the path ahead, and whenever the goal changes.
3. **Control**: a PID on the heading error to a lookahead point on the path, and a speed
   law that slows for large heading errors (turning on the spot above ``turn_in_place``)
   and for small forward LiDAR clearance, within the platform's ``v_max`` and ``omega_max``.

The robot cannot reverse, and the safety layer holds v = 0 while anything in the forward
scan is within d_min; after a persistent stop the controller turns the way the safety
layer's escape heading points until the scan is clear, drives straight out, and replans.

It uses no semantics (victim likelihood, hazards), as in the paper; the mission's safety
layer still has the last word on every action. When no reachable frontier remains, the
robot turns on the spot for ``look_turn`` seconds to look around, then drives to the
least-recently-visited reachable free area (a coarse last-visit map of its estimated
positions), looks around again, and so on; frontiers that appear meanwhile are taken up.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ucmesl_cli.baselines.frontiers import (
    INFLATION_PENALTY,
    classify,
    cost_grid,
    dijkstra,
    disc,
    distance_within,
    extract_path,
    frontier_cells,
    plan_path,
)
from ucmesl_cli.config import Config, FrontierPIDConfig
from ucmesl_cli.estimation.onboard import footprint_distance
from ucmesl_cli.mission.safety import escape_heading

if TYPE_CHECKING:
    from ucmesl_cli.mission.controllers import ControllerSpec
    from ucmesl_cli.mission.mission import Mission

EXPLORE, FACE, LOOK, WANDER, RECOVER = 0, 1, 2, 3, 4
"""Modes: follow a path to a frontier, face a reached frontier, look around, wander, and
recover from a safety stop."""

MODE_NAMES = ("explore", "face", "look", "wander", "recover")

APPROACH_RADIUS = 0.4
"""A passable cell this close to a frontier cell reaches that frontier, in m (ours)."""

GOAL_KEEP_RADIUS = 0.5
"""The committed frontier is explored once no frontier cell is left this close to it (ours)."""

FACE_TIME = 3.0
"""Longest time spent turning toward a reached frontier, in s (ours)."""

FACED = 0.25
"""Heading error at which a reached frontier counts as looked at, in rad (ours)."""

CHECK_AHEAD = 30
"""Path cells ahead checked against the map every step for new obstacles (ours)."""

WANDER_MIN = 1.0
"""Wander goals are at least this far from the robot, in m (ours)."""

RECOVER_DRIVE = 1.0
"""Seconds of driving straight out after the recovery turn (ours)."""

RECOVER_MAX = 10.0
"""A recovery that has not freed the robot after this long gives up its goal, s (ours)."""

MAX_RECOVERIES = 2
"""Recoveries on the way to one goal before that goal is given up (ours)."""

STOP_PERSIST = 8
"""Net safety-stopped steps that start a recovery (ours)."""

CLEAR_STEPS = 3
"""Unstopped steps in a row that end the recovery turn (ours)."""
"""Recoveries on the way to one goal before that goal is given up (ours)."""

UNSTICK_DISTANCE = 0.5
UNSTICK_TIME = 15.0
"""A robot that stayed within UNSTICK_DISTANCE m for UNSTICK_TIME s gives up its goal, well
before the episode's stuck termination (30 s within 0.25 m, Sec. 7.1) (ours)."""


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass
class _Track:
    """One episode's planner state."""

    visits: np.ndarray
    """Coarse last-visit times (s) of the estimated positions; -inf = never."""
    mode: int = EXPLORE
    mode_t: float = 0.0
    path: np.ndarray | None = None
    """(P, 2) world xy of the path cells."""
    cells: np.ndarray | None = None
    """(P, 2) the same cells (iy, ix)."""
    cum: np.ndarray | None = None
    """(P,) path length up to each cell, in m."""
    idx: int = 0
    goal: tuple[int, int] | None = None
    """Approach cell (iy, ix) of the committed frontier (or wander goal)."""
    frontier: np.ndarray | None = None
    """(2,) cell (iy, ix) of the committed frontier."""
    blacklist: list[tuple[int, int]] = field(default_factory=list)
    best: float = math.inf
    best_t: float = 0.0
    faced_t: float = math.nan
    need_plan: bool = True
    resume: int = EXPLORE
    """Mode to go back to after a recovery."""
    turn: float = 1.0
    """Sign of the recovery turn."""
    drive_t: float = math.nan
    """When the recovery's straight drive began (NaN: still turning)."""
    recoveries: int = 0
    stops: int = 0
    """Recent safety stops (+1 per stopped step, -1 per free one)."""
    clear_steps: int = 0
    """Consecutive unstopped steps during the recovery turn."""
    """Recoveries since the current goal was chosen."""
    anchor: np.ndarray | None = None
    """Estimated position the robot must move away from to count as not stuck."""
    anchor_t: float = 0.0


class FrontierPID:
    """Frontier exploration with a PID path follower, batched over a mission's episodes.

    Args:
        cfg: resolved config (``cfg.baselines.frontier``, robot limits, map thresholds).
        n: number of episodes B.
    """

    def __init__(self, cfg: Config, n: int) -> None:
        self.cfg = cfg
        self.p: FrontierPIDConfig = cfg.baselines.frontier
        self.n = n
        self.v_max = float(cfg.robot.v_max)
        self.omega_max = float(cfg.robot.omega_max)
        self.dt = float(cfg.episode.dt)
        self.half_width = cfg.robot.width / 2.0
        self.d_min = float(cfg.safety.d_min)
        self.tracks: list[_Track] = []
        self.episode_steps = np.zeros(n, dtype=np.int64)
        """(B,) steps of each slot's episode so far (its replan clock)."""
        self.integral = np.zeros(n)
        self.prev_error = np.full(n, np.nan)
        self.plan_time = 0.0
        """Seconds spent in goal selection and path planning."""
        self.plans = 0
        """Number of replans."""
        self.heading_error = np.zeros(n)
        """(B,) the heading error (rad) the PID acted on at the last step."""

    # ------------------------------------------------------------------ protocol
    def reset(self, mission: Mission) -> None:
        """Forget every episode's plan (new mission)."""
        if mission.n != self.n:
            raise ValueError(f"controller built for {self.n} episodes, mission has {mission.n}")
        occ = mission.belief.occ
        self.res = occ.res
        self.l_lo, self.l_hi = occ.l_lo, occ.l_hi
        self.tracks = [self._fresh_track(occ, b) for b in range(self.n)]
        self._offset = footprint_distance(mission.scan.angles, self.cfg.robot.length,
                                          self.cfg.robot.width)
        self.episode_steps[:] = 0
        self.integral[:] = 0.0
        self.prev_error[:] = np.nan

    def _fresh_track(self, occ, b: int) -> _Track:
        cell = self.p.visit_cell
        ny, nx = (int(v) for v in occ.shapes[b])
        shape = (max(1, math.ceil(ny * self.res / cell)), max(1, math.ceil(nx * self.res / cell)))
        return _Track(visits=np.full(shape, -np.inf))

    def reset_slots(self, mission: Mission, rows: np.ndarray) -> None:
        """Forget the plans of the slots ``rows``, where new episodes have just started."""
        for b in np.asarray(rows, dtype=np.int64).tolist():
            self.tracks[b] = self._fresh_track(mission.belief.occ, b)
            self.episode_steps[b] = 0
            self.integral[b] = 0.0
            self.prev_error[b] = np.nan
            self.heading_error[b] = 0.0

    def act(self, obs: np.ndarray, g: np.ndarray, mission: Mission) -> np.ndarray:
        """(B, 2) raw (v, omega) for the current step."""
        clock = np.broadcast_to(np.asarray(mission.t, dtype=np.float64), (self.n,))
        est = np.asarray(mission.belief.est_pose, dtype=np.float64)
        front, clear = self._clearances(mission)
        active = ~np.asarray(mission.done, dtype=bool)
        error = np.zeros(self.n)
        drive = np.zeros(self.n, dtype=bool)
        spin = np.full(self.n, np.nan)
        creep = np.zeros(self.n, dtype=bool)
        logodds = mission.belief.occ.logodds
        for b in np.flatnonzero(active):
            t = float(clock[b])
            tr = self.tracks[b]
            self._visit(tr, est[b], t)
            self._unstick(b, tr, est[b], t)
            self._recovery(b, tr, mission, clear[b], front[b], t)
            if tr.mode == RECOVER:
                if math.isnan(tr.drive_t):
                    spin[b] = tr.turn * 0.8 * self.omega_max
                else:
                    creep[b] = True
                continue
            self._check_progress(b, tr, est[b], t, logodds[b])
            if tr.need_plan or self.episode_steps[b] % self.p.replan_every == 0:
                t0 = time.perf_counter()
                self._plan(b, tr, mission, est[b], t)
                self.plan_time += time.perf_counter() - t0
                self.plans += 1
            if tr.mode == LOOK:
                spin[b] = 0.8 * self.omega_max
            elif tr.mode == FACE:
                fy, fx = self._centre(tr.frontier)
                error[b] = wrap(math.atan2(fy - est[b, 1], fx - est[b, 0]) - est[b, 2])
                if abs(error[b]) < FACED and math.isnan(tr.faced_t):
                    tr.faced_t = t
            elif tr.path is not None:
                lx, ly = self._lookahead(tr, est[b])
                error[b] = wrap(math.atan2(ly - est[b, 1], lx - est[b, 0]) - est[b, 2])
                drive[b] = True
        self.episode_steps += 1
        self.heading_error = error
        return self._command(error, drive, spin, creep, front, active)

    # ------------------------------------------------------------------ control
    def _clearances(self, mission: Mission) -> tuple[np.ndarray, np.ndarray]:
        """(B,) forward-sector and whole-scan LiDAR clearance from the footprint, in m."""
        scan = mission.scan
        ranges = np.where(scan.missing, scan.max_range[:, None], scan.ranges)
        gap = ranges - self._offset
        sector = np.abs(scan.angles) <= self.p.front_sector
        return gap[:, sector].min(axis=1), gap.min(axis=1)

    def _recovery(self, b: int, tr: _Track, mission: Mission, clear: float, front: float,
                  t: float) -> None:
        """Enter, advance or leave the recovery from a safety stop (Sec. 5.5).

        The safety layer holds v = 0 while anything in the scan is closer than d_min; steering
        back to a path that points past the obstacle would fight its escape turn forever. So
        the robot turns the way the escape heading points until the scan is clear, drives
        straight out for ``RECOVER_DRIVE`` seconds, then replans from there.
        """
        stopped = self._stopped(mission, b, clear)
        tr.stops = tr.stops + 1 if stopped else max(tr.stops - 1, 0)
        if stopped:
            # Turn the way the safety layer's escape turn goes (Eq. 18), never against it.
            tr.turn = self._escape_sign(mission, b)
        if tr.mode != RECOVER:
            # Single stops come and go with LiDAR noise; only a persistent one needs this.
            if tr.stops < STOP_PERSIST:
                return
            tr.resume = tr.mode if tr.mode in (EXPLORE, WANDER) else EXPLORE
            tr.recoveries += 1
            if tr.recoveries > MAX_RECOVERIES:
                # The goal keeps leading into the safety stop: give it up.
                tr.mode = tr.resume
                self._give_up(b, tr, t)
                tr.resume = EXPLORE
            self._set_mode(b, tr, RECOVER, t)
            tr.drive_t, tr.stops, tr.clear_steps = math.nan, 0, 0
            return
        if t - tr.mode_t > RECOVER_MAX:
            self._end_recovery(b, tr, t)
            self._give_up(b, tr, t)
        elif math.isnan(tr.drive_t):
            tr.clear_steps = 0 if stopped else tr.clear_steps + 1
            if tr.clear_steps >= CLEAR_STEPS:
                tr.drive_t, tr.stops = t, 0
        elif tr.stops >= STOP_PERSIST // 2:
            tr.drive_t, tr.clear_steps = math.nan, 0
        elif t - tr.drive_t >= RECOVER_DRIVE or front < self.p.stop_distance:
            self._end_recovery(b, tr, t)

    def _stopped(self, mission: Mission, b: int, clear: float) -> bool:
        """Whether the safety layer stopped the robot on the last step."""
        flags = getattr(mission, "flags", None)
        if flags is None or getattr(mission, "safety", None) is None:
            return clear < self.d_min
        return bool(flags["emergency_stop"][b])

    def _escape_sign(self, mission: Mission, b: int) -> float:
        """+1 (left) or -1 (right): the side of the safety layer's escape heading."""
        safety = getattr(mission, "safety", None)
        committed = None if safety is None else safety.escape_direction
        if committed is not None and committed[b] != 0.0:
            return float(committed[b])
        scan, sc = mission.scan, self.cfg.safety
        heading = escape_heading(scan.ranges[b:b + 1], scan.missing[b:b + 1], scan.angles,
                                 scan.max_range[b:b + 1], sc.escape_arc, sc.escape_window)[0]
        if abs(heading) <= sc.escape_window:
            # Straight ahead is most open: the safety layer turns away from the nearest return.
            r = np.where(scan.missing[b], np.inf, scan.ranges[b])
            heading = -scan.angles[int(np.argmin(r))]
        return 1.0 if heading >= 0.0 else -1.0

    def _unstick(self, b: int, tr: _Track, pose: np.ndarray, t: float) -> None:
        """Give up the goal when the robot has not moved ``UNSTICK_DISTANCE`` in a while."""
        if tr.anchor is None or math.hypot(pose[0] - tr.anchor[0],
                                           pose[1] - tr.anchor[1]) > UNSTICK_DISTANCE:
            tr.anchor, tr.anchor_t = pose[:2].copy(), t
        elif t - tr.anchor_t > UNSTICK_TIME:
            tr.anchor, tr.anchor_t = pose[:2].copy(), t
            if tr.mode == RECOVER:
                self._end_recovery(b, tr, t)
            self._give_up(b, tr, t)

    def _end_recovery(self, b: int, tr: _Track, t: float) -> None:
        self._set_mode(b, tr, tr.resume, t)
        tr.drive_t = math.nan
        tr.need_plan = True

    def _command(self, error: np.ndarray, drive: np.ndarray, spin: np.ndarray,
                 creep: np.ndarray, front: np.ndarray, active: np.ndarray) -> np.ndarray:
        """PID heading control and the speed law, vectorised over the batch."""
        p, dt = self.p, self.dt
        spinning = np.isfinite(spin)
        steer = (drive | ~(spinning | creep)) & active
        self.integral = np.where(steer, np.clip(self.integral + error * dt, -p.integral_limit,
                                                p.integral_limit), 0.0)
        derivative = np.where(np.isnan(self.prev_error), 0.0,
                              wrap(error - np.nan_to_num(self.prev_error)) / dt)
        omega = p.kp * error + p.ki * self.integral + p.kd * derivative
        self.prev_error = np.where(steer, error, np.nan)
        heading = np.clip(1.0 - np.abs(error) / p.turn_in_place, 0.0, 1.0)
        span = max(p.slow_distance - p.stop_distance, 1e-9)
        room = np.clip((front - p.stop_distance) / span, 0.0, 1.0)
        v = np.where(drive, self.v_max * heading * room, 0.0)
        v = np.where(creep, 0.5 * self.v_max * room, v)
        omega = np.where(spinning, spin, np.where(creep, 0.0, omega))
        omega = np.where(active, np.clip(omega, -self.omega_max, self.omega_max), 0.0)
        return np.column_stack([np.where(active, v, 0.0), omega])

    def _reset_pid(self, b: int) -> None:
        self.integral[b] = 0.0
        self.prev_error[b] = np.nan

    # ------------------------------------------------------------------ path following
    def _centre(self, cell: np.ndarray | tuple[int, int]) -> tuple[float, float]:
        """World (y, x) of a cell centre."""
        return (float(cell[0]) + 0.5) * self.res, (float(cell[1]) + 0.5) * self.res

    def _lookahead(self, tr: _Track, pose: np.ndarray) -> tuple[float, float]:
        """The path point ``lookahead`` metres past the nearest point ahead (x, y)."""
        path, cum = tr.path, tr.cum
        hi = min(len(path), tr.idx + 20)
        d = np.hypot(path[tr.idx:hi, 0] - pose[0], path[tr.idx:hi, 1] - pose[1])
        tr.idx += int(np.argmin(d))
        j = int(np.searchsorted(cum, cum[tr.idx] + self.p.lookahead))
        j = min(j, len(path) - 1)
        return float(path[j, 0]), float(path[j, 1])

    def _remaining(self, tr: _Track, pose: np.ndarray) -> float:
        """Path length left to the goal, in m."""
        near = math.hypot(tr.path[tr.idx, 0] - pose[0], tr.path[tr.idx, 1] - pose[1])
        return float(tr.cum[-1] - tr.cum[tr.idx]) + near

    def _visit(self, tr: _Track, pose: np.ndarray, t: float) -> None:
        cell = self.p.visit_cell
        iy = min(max(int(pose[1] // cell), 0), tr.visits.shape[0] - 1)
        ix = min(max(int(pose[0] // cell), 0), tr.visits.shape[1] - 1)
        tr.visits[iy, ix] = t

    def _set_mode(self, b: int, tr: _Track, mode: int, t: float) -> None:
        if mode != tr.mode:
            self._reset_pid(b)
        tr.mode, tr.mode_t = mode, t
        if mode in (FACE, LOOK):
            tr.path = tr.cells = tr.cum = None
            tr.faced_t = math.nan

    def _check_progress(self, b: int, tr: _Track, pose: np.ndarray, t: float,
                        logodds: np.ndarray) -> None:
        """Mode transitions that do not need the map: goal reached, stalled, blocked, timers."""
        p = self.p
        if tr.mode == LOOK:
            if t - tr.mode_t >= p.look_turn:
                tr.need_plan = True
            return
        if tr.mode == FACE:
            faced = not math.isnan(tr.faced_t) and t - tr.faced_t >= 1.0
            if faced or t - tr.mode_t >= FACE_TIME:
                # Reached and looked at, yet a frontier after the next map update: give up on it.
                tr.blacklist.append(tuple(int(v) for v in tr.frontier))
                tr.frontier, tr.goal = None, None
                self._set_mode(b, tr, EXPLORE, t)
                tr.need_plan = True
            return
        if tr.path is None:
            tr.need_plan = True
            return
        left = self._remaining(tr, pose)
        if math.hypot(tr.path[-1, 0] - pose[0], tr.path[-1, 1] - pose[1]) < p.goal_tolerance:
            if tr.mode == EXPLORE and tr.frontier is not None:
                self._set_mode(b, tr, FACE, t)
            else:
                self._set_mode(b, tr, LOOK, t)
            return
        if left < tr.best - p.stall_progress:
            tr.best, tr.best_t = left, t
        elif t - tr.best_t > p.stall_time:
            self._give_up(b, tr, t)
            return
        ahead = tr.cells[tr.idx:tr.idx + CHECK_AHEAD]
        if (logodds[ahead[:, 0], ahead[:, 1]] > self.l_hi).any():
            tr.need_plan = True

    def _give_up(self, b: int, tr: _Track, t: float) -> None:
        """The goal could not be reached: blacklist a frontier, or mark a wander goal visited."""
        if tr.mode == EXPLORE and tr.frontier is not None:
            tr.blacklist.append(tuple(int(v) for v in tr.frontier))
        elif tr.goal is not None:
            cell = self.p.visit_cell
            gy, gx = self._centre(tr.goal)
            tr.visits[min(int(gy // cell), tr.visits.shape[0] - 1),
                      min(int(gx // cell), tr.visits.shape[1] - 1)] = t
        tr.frontier, tr.goal, tr.path = None, None, None
        self._set_mode(b, tr, EXPLORE, t)
        tr.need_plan = True

    # ------------------------------------------------------------------ planning
    def _plan(self, b: int, tr: _Track, mission: Mission, pose: np.ndarray, t: float) -> None:
        """Goal selection and path planning for episode ``b`` on its current belief map."""
        p = self.p
        tr.need_plan = False
        if tr.mode == FACE or (tr.mode == LOOK and t - tr.mode_t < p.look_turn):
            return
        occ = mission.belief.occ
        ny, nx = (int(v) for v in occ.shapes[b])
        grid = occ.logodds[b, :ny, :nx]
        start = (min(max(int(pose[1] / self.res), 0), ny - 1),
                 min(max(int(pose[0] / self.res), 0), nx - 1))
        # Work on the bounding box of the cells the robot has observed (plus the robot and a
        # rim of unknown cells, so frontiers on the box edge are still found).
        seen = grid != 0
        rows, cols = np.flatnonzero(seen.any(axis=1)), np.flatnonzero(seen.any(axis=0))
        pad = int(math.ceil(p.soft_radius / self.res)) + 2
        y0 = max(min(rows[0] if len(rows) else start[0], start[0]) - pad, 0)
        y1 = min(max(rows[-1] if len(rows) else start[0], start[0]) + pad + 1, ny)
        x0 = max(min(cols[0] if len(cols) else start[1], start[1]) - pad, 0)
        x1 = min(max(cols[-1] if len(cols) else start[1], start[1]) + pad + 1, nx)
        off = np.array([y0, x0])
        free, occupied, unknown = classify(grid[y0:y1, x0:x1], self.l_lo, self.l_hi)
        s0 = (start[0] - y0, start[1] - x0)
        cost = cost_grid(free, occupied, unknown, self.res,
                         hard_radius=self.half_width + p.inflation_margin,
                         penalty_radius=p.penalty_radius,
                         soft_radius=p.soft_radius, soft_weight=p.soft_weight, start=s0)
        frontier, _ = frontier_cells(free, unknown, min_cluster=p.min_cluster)
        if tr.blacklist:
            frontier &= ~disc(frontier.shape, np.array(tr.blacklist) - off,
                              p.blacklist_radius / self.res)
        was_looking = tr.mode == LOOK

        def path_to(goal: tuple[int, int] | None) -> np.ndarray | None:
            if goal is None:
                return None
            g = (goal[0] - y0, goal[1] - x0)
            if not (0 <= g[0] < cost.shape[0] and 0 <= g[1] < cost.shape[1]
                    and np.isfinite(cost[g])):
                return None
            cells = plan_path(cost, s0, g)
            return None if cells is None else cells + off

        # Keep the committed frontier while it is still one and a path to it still exists.
        if tr.mode == EXPLORE and tr.frontier is not None:
            fy, fx = (int(v) for v in np.asarray(tr.frontier) - off)
            r = int(math.ceil(GOAL_KEEP_RADIUS / self.res))
            still = frontier[max(fy - r, 0):max(fy + r + 1, 0),
                             max(fx - r, 0):max(fx + r + 1, 0)].any()
            cells = path_to(tr.goal) if still else None
            if cells is not None:
                self._set_path(b, tr, cells, keep_goal=True, t=t)
                return
            if still:
                # Still a frontier, but no longer reachable: blacklist it.
                tr.blacklist.append(tuple(int(v) for v in tr.frontier))
                frontier &= ~disc(frontier.shape, np.array([(fy, fx)]),
                                  p.blacklist_radius / self.res)
            tr.frontier = tr.goal = None
        if frontier.any():
            # The nearest frontier by path cost: Dijkstra to any passable cell near one.
            approach = distance_within(frontier, APPROACH_RADIUS / self.res) <= (
                APPROACH_RADIUS / self.res)
            # Only goals clear of the safety layer's stop distance (the penalty band).
            _, parent, found = dijkstra(cost, s0, approach & (cost < INFLATION_PENALTY))
            if found >= 0:
                cells = extract_path(parent, found, cost.shape[1])
                end = cells[-1]
                fc = np.argwhere(frontier)
                near = fc[np.argmin(((fc - end) ** 2).sum(axis=1))]
                tr.goal = (int(end[0] + y0), int(end[1] + x0))
                tr.frontier = near + off
                self._set_mode(b, tr, EXPLORE, t)
                self._set_path(b, tr, cells + off, keep_goal=False, t=t)
                return
        # No reachable frontier: look around first, then wander.
        if not was_looking and tr.mode != WANDER:
            self._set_mode(b, tr, LOOK, t)
            return
        if tr.mode == WANDER:
            cells = path_to(tr.goal)
            if cells is not None:
                self._set_path(b, tr, cells, keep_goal=True, t=t)
                return
        self._wander(b, tr, cost, s0, off, t)

    def _wander(self, b: int, tr: _Track, cost: np.ndarray, start: tuple[int, int],
                off: np.ndarray, t: float) -> None:
        """Drive to the least-recently-visited reachable free cell (ties: the nearest)."""
        p = self.p
        ny, nx = cost.shape
        dist, parent, _ = dijkstra(cost, start)
        dist = dist.reshape(ny, nx)
        clear_cost = 1.0 + p.soft_weight
        iy, ix = np.nonzero(np.isfinite(dist) & (cost < clear_cost))
        far = np.hypot(iy - start[0], ix - start[1]) * self.res >= WANDER_MIN
        iy, ix = iy[far], ix[far]
        if not len(iy):
            self._set_mode(b, tr, LOOK, t)
            return
        k = self.res / p.visit_cell
        vy = np.minimum(((iy + off[0]) * k).astype(np.int64), tr.visits.shape[0] - 1)
        vx = np.minimum(((ix + off[1]) * k).astype(np.int64), tr.visits.shape[1] - 1)
        last = np.maximum(tr.visits[vy, vx], -1e9)
        # Oldest visit first; the travel time breaks ties and trades age for distance.
        score = last + dist[iy, ix] * self.res / self.v_max
        i = int(np.argmin(score))
        tr.goal, tr.frontier = (int(iy[i] + off[0]), int(ix[i] + off[1])), None
        self._set_mode(b, tr, WANDER, t)
        cells = extract_path(parent, int(iy[i]) * nx + int(ix[i]), nx) + off
        self._set_path(b, tr, cells, keep_goal=False, t=t)

    def _set_path(self, b: int, tr: _Track, cells: np.ndarray, *, keep_goal: bool,
                  t: float) -> None:
        xy = (cells[:, ::-1].astype(np.float64) + 0.5) * self.res
        tr.cells, tr.path = cells, xy
        seg = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
        tr.cum = np.concatenate([[0.0], np.cumsum(seg)])
        tr.idx = 0
        if not keep_goal:
            tr.best, tr.best_t = math.inf, t
            tr.recoveries = 0
            self._reset_pid(b)

    def mode_counts(self) -> dict[str, int]:
        """How many episodes are in each mode (for diagnostics)."""
        modes = [tr.mode for tr in self.tracks]
        return {name: modes.count(i) for i, name in enumerate(MODE_NAMES)}


def frontier_pid_controller(spec: ControllerSpec, cfg: Config, n: int) -> FrontierPID:
    """Registry factory (``"frontier-pid"``): the baseline is deterministic."""
    if spec.params:
        raise ValueError(f"frontier-pid takes its settings from cfg.baselines.frontier, "
                         f"not spec.params ({sorted(spec.params)})")
    return FrontierPID(cfg, n)


__all__ = ["FrontierPID", "frontier_pid_controller", "wrap"]
