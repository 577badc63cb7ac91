"""Per-episode behaviour descriptors (Sec. 5.2.1, App. A.1) and the episode accumulator.

The descriptor of a policy is ``b = (rho, eta, kappa)``:

* ``rho``: risk exposure, the mean hazard cost ``c_haz`` along the episode;
* ``eta``: uncertainty preference, the mean local occupancy entropy ``H_N(x_t)``;
* ``kappa``: search style, path tortuosity plus a turning-rate variance term.

Raw values are mapped to ``[0, 1]`` with the pilot-episode percentiles (Eq. A1-A3); the
archive side is ``qd/descriptors.py`` (the percentiles of the pilot episodes) and
``storage/elites.py`` (the grid cells).

:class:`EpisodeAccumulator` keeps running sums for a batch of episodes so that the episode
engine never stores a per-step trace: one :meth:`~EpisodeAccumulator.add` call per control
step, one :meth:`~EpisodeAccumulator.finish` at the end, which also scores Q (Sec. 5.2.2,
``mission/quality.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ucmesl_cli.mission.quality import collision_score, quality, victim_scores

_accumulate_step = None
"""The compiled step of :meth:`EpisodeAccumulator.add`, imported on its first call."""


def risk_exposure(c_haz: np.ndarray) -> float | np.ndarray:
    """Risk exposure rho = mean of c_haz(s_t) over the episode (Sec. 5.2.1).

    Args:
        c_haz: (..., T) hazard cost in [0, 1] at each step.

    Returns:
        The mean over the last axis: a float for a (T,) input, else a (...,) array.
    """
    return _mean_last(c_haz)


def uncertainty_preference(h_local: np.ndarray) -> float | np.ndarray:
    """Uncertainty preference eta = mean local occupancy entropy H_N(x_t) (Sec. 5.2.1).

    Args:
        h_local: (..., T) mean normalised entropy of the local window at each step.

    Returns:
        The mean over the last axis: a float for a (T,) input, else a (...,) array.
    """
    return _mean_last(h_local)


def _mean_last(x: np.ndarray) -> float | np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1] == 0:
        raise ValueError("need at least one step to average over")
    m = x.mean(axis=-1)
    return float(m) if m.ndim == 0 else m


def tortuosity(positions: np.ndarray, omega: np.ndarray, epsilon: float, nu: float) -> float:
    """Raw search-style value kappa = L / (D + epsilon) + nu Var(omega) (Sec. 5.2.1).

    The printed formula ``min(1, L / (D + eps)) - 1 + nu Var(omega)`` collapses to
    ``nu Var(omega)`` because L >= D; App. A.1's raw range [1.02, 8.74] matches the ratio
    without the min and the -1, so that is what is computed here (PAPER-NOTES 2). The value is
    mapped to [0, 1] later by the percentile normalisation (Eq. A3).

    Args:
        positions: (T, 2) robot positions in m, the first being the start.
        omega: (T,) angular rates in rad/s; the variance is the population variance.
        epsilon: denominator guard in m (``cfg.descriptor.epsilon``).
        nu: weight of the variance (``cfg.descriptor.nu``).

    Returns:
        Raw kappa (>= 0; about 1 + nu Var(omega) for a straight run much longer than epsilon).
    """
    positions = np.asarray(positions, dtype=np.float64)
    omega = np.asarray(omega, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2 or len(positions) == 0:
        raise ValueError(f"positions must have shape (T, 2) with T >= 1, got {positions.shape}")
    if omega.size == 0:
        raise ValueError("omega must hold at least one step")
    path_length = float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())
    displacement = float(np.linalg.norm(positions[-1] - positions[0]))
    return path_length / (displacement + epsilon) + nu * float(np.var(omega))


def descriptor_ranges(descriptor_cfg: Any) -> np.ndarray:
    """The (3, 2) [p1, p99] rows of rho, eta, kappa from a ``DescriptorConfig`` (App. A.1)."""
    return np.array([descriptor_cfg.rho_range, descriptor_cfg.eta_range,
                     descriptor_cfg.kappa_range], dtype=np.float64)


def normalize(raw: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """Percentile normalisation clip((x - p1) / (p99 - p1), 0, 1) (Eq. A1-A3).

    Args:
        raw: (N, 3) raw rho, eta, kappa.
        ranges: (3, 2) [p1, p99] per descriptor, p99 > p1.

    Returns:
        (N, 3) normalised descriptors in [0, 1].
    """
    raw = _check_batch3(raw, "raw")
    ranges = np.asarray(ranges, dtype=np.float64)
    if ranges.shape != (3, 2):
        raise ValueError(f"ranges must have shape (3, 2), got {ranges.shape}")
    lo, hi = ranges[:, 0], ranges[:, 1]
    if not np.all(hi > lo):
        raise ValueError(f"each range needs p99 > p1, got {ranges.tolist()}")
    return np.clip((raw - lo) / (hi - lo), 0.0, 1.0)


def _check_batch3(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {x.shape}")
    return x


class EpisodeAccumulator:
    """Running descriptor and quality statistics for n episodes stepped in lockstep.

    Nothing per-step is stored: path length, displacement from the start, a Welford
    variance of omega, the energy sum, collision and near-miss counters, and the sums of
    c_haz and H_N. Steps where ``active`` is False (the episode has ended) change nothing.

    Args:
        n: number of episodes in the batch.
        epsilon: tortuosity denominator guard in m (``cfg.descriptor.epsilon``).
        nu: weight of Var(omega) in kappa (``cfg.descriptor.nu``).
        energy_lambda: lambda weighting |omega| in S_energy (``cfg.quality.energy_lambda``).
        d_near: near-miss clearance in m (``cfg.safety.d_near``).
        n_near: near-miss persistence in steps (``cfg.safety.n_near``).
        alpha: discovery-time decay in 1/s (``cfg.quality.alpha``).
        near_miss_beta: beta of S_collision (``cfg.quality.near_miss_beta``).
        weights: w1..w5 of Q (``cfg.quality.weights``).
        d_rearm: clearance in m the robot must regain (for ``n_near`` steps) before another
            near miss counts (``cfg.quality.near_miss_rearm``; at most ``d_near`` re-arms as
            soon as the range is back at ``d_near``).
        horizon: the episode horizon in control steps (``cfg.steps_per_episode``); 0 scores
            every episode over the steps it ran. With a horizon, the event counts of an
            episode that ended early (S_collision's collisions and near misses) are scaled to
            the horizon at the episode's own rate (Sec. 5.2.2 read over T_max; see
            :meth:`horizon_scale`).
        eta_mean: ``"time"``: eta is the mean of H_N over the steps (Sec. 5.2.1 as printed);
            ``"path"``: over the path, each step weighted by the distance moved
            (``cfg.descriptor.eta_mean``).
        ranges: (3, 2) [p1, p99] of rho, eta, kappa used for the normalised descriptor and
            for the rho term of Q.
        start: optional (n, 2) start positions. Without it the position of the first active
            step is taken as the start (the first step's motion is then not counted).
    """

    def __init__(self, n: int, *, epsilon: float, nu: float, energy_lambda: float,
                 d_near: float, n_near: int, alpha: float, near_miss_beta: float,
                 weights: Sequence[float], ranges: np.ndarray,
                 start: np.ndarray | None = None, d_rearm: float = 0.0,
                 horizon: int = 0, eta_mean: str = "time") -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        if n_near < 1:
            raise ValueError(f"n_near must be >= 1, got {n_near}")
        self.n = n
        self.epsilon = float(epsilon)
        self.nu = float(nu)
        self.energy_lambda = float(energy_lambda)
        self.d_near = float(d_near)
        self.n_near = int(n_near)
        self.alpha = float(alpha)
        self.near_miss_beta = float(near_miss_beta)
        self.d_rearm = max(float(d_rearm), self.d_near)
        if horizon < 0:
            raise ValueError(f"horizon must be >= 0, got {horizon}")
        self.horizon = int(horizon)
        if eta_mean not in ("time", "path"):
            raise ValueError(f"eta_mean must be 'time' or 'path', got {eta_mean!r}")
        self.eta_mean = eta_mean
        self.weights = tuple(float(w) for w in weights)
        if len(self.weights) != 5:
            raise ValueError(f"weights must hold w1..w5, got {len(self.weights)} values")
        self.ranges = np.asarray(ranges, dtype=np.float64)
        normalize(np.zeros((1, 3)), self.ranges)  # validates the ranges early

        self.steps = np.zeros(n, dtype=np.int64)
        self.sum_c_haz = np.zeros(n)
        self.sum_h_local = np.zeros(n)
        self.sum_h_path = np.zeros(n)
        self.sum_energy = np.zeros(n)
        self.path_length = np.zeros(n)
        self.start = np.full((n, 2), np.nan)
        self.last_pos = np.full((n, 2), np.nan)
        self.omega_mean = np.zeros(n)
        self.omega_m2 = np.zeros(n)
        self.collisions = np.zeros(n, dtype=np.int64)
        self.near_misses = np.zeros(n, dtype=np.int64)
        self.near_run = np.zeros(n, dtype=np.int64)
        self.clear_run = np.zeros(n, dtype=np.int64)
        if start is not None:
            start = np.asarray(start, dtype=np.float64)
            if start.shape != (n, 2):
                raise ValueError(f"start must have shape ({n}, 2), got {start.shape}")
            self.start[:] = start
            self.last_pos[:] = start

    @classmethod
    def from_config(cls, n: int, cfg: Any, ranges: np.ndarray | None = None,
                    start: np.ndarray | None = None) -> EpisodeAccumulator:
        """An accumulator with every constant taken from a ``Config``.

        Args:
            n: number of episodes.
            cfg: the resolved ``ucmesl_cli.config.Config``.
            ranges: (3, 2) normalisation ranges; defaults to the config's p1/p99 ranges.
            start: optional (n, 2) start positions.
        """
        if ranges is None:
            ranges = descriptor_ranges(cfg.descriptor)
        return cls(n, epsilon=cfg.descriptor.epsilon, nu=cfg.descriptor.nu,
                   energy_lambda=cfg.quality.energy_lambda, d_near=cfg.safety.d_near,
                   n_near=cfg.safety.n_near, alpha=cfg.quality.alpha,
                   near_miss_beta=cfg.quality.near_miss_beta, weights=cfg.quality.weights,
                   ranges=ranges, start=start, d_rearm=cfg.quality.near_miss_rearm,
                   horizon=cfg.steps_per_episode if cfg.quality.score_horizon else 0,
                   eta_mean=cfg.descriptor.eta_mean)

    def assign_rows(self, rows: np.ndarray, fresh: EpisodeAccumulator) -> None:
        """Episodes ``rows`` start again with ``fresh``'s state (an accumulator of
        ``len(rows)`` episodes, e.g. new ones from :meth:`from_config`)."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        if fresh.n != rows.size:
            raise ValueError(f"fresh accumulator has {fresh.n} episodes for {rows.size} rows")
        for name, value in vars(self).items():
            if (isinstance(value, np.ndarray) and value.ndim and value.shape[0] == self.n
                    and name != "ranges"):
                value[rows] = getattr(fresh, name)

    def add(self, c_haz: np.ndarray, h_local: np.ndarray, pos: np.ndarray, v: np.ndarray,
            omega: np.ndarray, min_clearance: np.ndarray, collided: np.ndarray,
            active: np.ndarray) -> None:
        """Fold one control step into the running sums.

        Args:
            c_haz: (n,) ground-truth hazard cost c_haz(s_t) in [0, 1].
            h_local: (n,) local occupancy entropy H_N(x_t) in [0, 1].
            pos: (n, 2) robot position in m after the step.
            v: (n,) applied linear speed in m/s.
            omega: (n,) applied angular rate in rad/s.
            min_clearance: (n,) minimum LiDAR range in m; NaN (no return) ends a near-miss run.
            collided: (n,) bool, a new contact began during this step.
            active: (n,) bool, the episode was still running during this step.
        """
        active = np.asarray(active, dtype=bool)
        if active.shape != (self.n,):
            raise ValueError(f"active must have shape ({self.n},), got {active.shape}")
        if not active.any():
            return
        pos = np.ascontiguousarray(pos, dtype=np.float64)
        if pos.shape != (self.n, 2):
            raise ValueError(f"pos must have shape ({self.n}, 2), got {pos.shape}")
        global _accumulate_step
        if _accumulate_step is None:
            # Imported here: reading archives (and the CLI's help) loads no numba.
            from ucmesl_cli.mission.accumulator_step import accumulate_step as _accumulate_step
        _accumulate_step(np.ascontiguousarray(c_haz, dtype=np.float64),
                        np.ascontiguousarray(h_local, dtype=np.float64), pos,
                        np.ascontiguousarray(v, dtype=np.float64),
                        np.ascontiguousarray(omega, dtype=np.float64),
                        np.ascontiguousarray(min_clearance, dtype=np.float64),
                        np.ascontiguousarray(collided, dtype=np.bool_), active,
                        self.energy_lambda, self.d_near, self.n_near, self.d_rearm, self.steps,
                        self.sum_c_haz, self.sum_h_local, self.sum_h_path, self.sum_energy,
                        self.path_length,
                        self.start, self.last_pos, self.omega_mean, self.omega_m2,
                        self.collisions, self.near_misses, self.near_run, self.clear_run)

    def raw_descriptors(self) -> np.ndarray:
        """(n, 3) raw rho, eta, kappa so far; zeros for an episode with no active step."""
        steps = np.maximum(self.steps, 1)
        rho = self.sum_c_haz / steps
        if self.eta_mean == "path":
            # mean of H_N over the path (docs/deviations.md, "Uncertainty preference"): 0
            # for a robot that never moved, which visited no uncertain place
            eta = np.where(self.path_length > 0,
                           self.sum_h_path / np.maximum(self.path_length, 1e-300), 0.0)
        else:
            eta = self.sum_h_local / steps
        has = self.steps > 0
        displacement = np.where(
            has, np.linalg.norm(np.nan_to_num(self.last_pos - self.start), axis=1), 0.0)
        var_omega = self.omega_m2 / steps
        # raw kappa = L / (D + eps) + nu Var(omega) (Sec. 5.2.1, PAPER-NOTES 2)
        kappa = self.path_length / (displacement + self.epsilon) + self.nu * var_omega
        return np.stack([rho, eta, kappa], axis=1)

    def horizon_scale(self) -> np.ndarray:
        """(n,) factor from the steps an episode ran to the horizon: T_max / T_run for an
        episode that ended early (at least 1; 1 without a horizon).

        Sec. 5.2.2 scores a policy over its episode of T_max. An episode that the stuck,
        collision, hazard or battery rule ends early stops earning (victims and coverage
        freeze), and its per-step means (rho, S_energy) keep their value; its event counts
        would freeze too, so that a robot that stops early would escape the collision term
        a robot that carries on the same way must pay. Scaling its counts to the horizon at
        its own rate charges it what it would have collected, so ending early never raises Q.
        """
        if self.horizon == 0:
            return np.ones(self.n)
        return np.maximum(self.horizon / np.maximum(self.steps, 1), 1.0)

    def finish(self, victim_times: Sequence[np.ndarray], coverage: np.ndarray
               ) -> dict[str, np.ndarray]:
        """Descriptors, quality terms, Q and mission metrics of every episode.

        Args:
            victim_times: n arrays, each the confirmation times in s of that episode's
                victims (may be empty).
            coverage: (n,) explored fraction of the free cells, S_coverage (Sec. 5.2.2).

        Returns:
            Dict of (n,) arrays: ``rho``, ``eta``, ``kappa`` (raw), ``rho_norm``,
            ``eta_norm``, ``kappa_norm`` (Eq. A1-A3), ``S_victim``, ``S_coverage``,
            ``S_energy``, ``S_collision``, ``Q``, ``steps``, ``collisions``, ``near_misses``,
            ``victims`` (count) and ``ttfv`` (first confirmation time in s, NaN if none).
        """
        if len(victim_times) != self.n:
            raise ValueError(f"victim_times must hold {self.n} arrays, got {len(victim_times)}")
        coverage = np.asarray(coverage, dtype=np.float64)
        if coverage.shape != (self.n,):
            raise ValueError(f"coverage must have shape ({self.n},), got {coverage.shape}")
        raw = self.raw_descriptors()
        b = normalize(raw, self.ranges)
        times = [np.asarray(t, dtype=np.float64).reshape(-1) for t in victim_times]
        s_victim = victim_scores(times, self.alpha)
        s_energy = self.sum_energy / np.maximum(self.steps, 1)
        s_collision = collision_score(self.collisions, self.near_misses,
                                      self.near_miss_beta) * self.horizon_scale()
        q = quality(s_victim, coverage, b[:, 0], s_energy, s_collision, self.weights)
        return {
            "rho": raw[:, 0], "eta": raw[:, 1], "kappa": raw[:, 2],
            "rho_norm": b[:, 0], "eta_norm": b[:, 1], "kappa_norm": b[:, 2],
            "S_victim": s_victim, "S_coverage": coverage.copy(), "S_energy": s_energy,
            "S_collision": s_collision, "Q": q,
            "steps": self.steps.copy(), "collisions": self.collisions.copy(),
            "near_misses": self.near_misses.copy(),
            "victims": np.array([t.size for t in times], dtype=np.int64),
            "ttfv": np.array([t.min() if t.size else np.nan for t in times]),
        }
