"""The per-step mission reward r(s_t, a_t) of Sec. 3.2 (Eq. 1-6), for end-to-end RL.

:func:`mission_reward` is the formula over batched arrays; :class:`MissionReward` turns a
:class:`~ucmesl_cli.mission.mission.Mission` step into its inputs:

* r_victim (Eq. 2): ``r_victim`` per *true* victim newly confirmed at this step. A new
  confirmation counts when it matches an unfound true victim within ``MATCH_RADIUS``, the
  rule the episode metrics use (``estimation.victims.match_confirmations``); false and
  duplicate confirmations earn nothing.
* r_coverage (Eq. 3): ``xi`` per newly explored ground-truth free cell, the step's change of
  |F_explored| = S_coverage x |F|. It is read from the occupancy grid's incremental counters
  (O(B)); it changes only on the steps the maps are updated (``cfg.maps.map_update_every``).
* r_hazard (Eq. 4): ``zeta`` x c_haz at the robot's true position.
* r_collision (Eq. 5): ``r_collision`` per step with a collision (a penalty: PAPER-NOTES 6).
* r_energy (Eq. 6): ``lambda_v |v| + lambda_omega |omega|`` of the action the robot applied,
  i.e. after the safety layer.

Ground truth is used here only to score, as in the metrics; the policy never sees it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ucmesl_cli.config import RewardConfig
from ucmesl_cli.estimation.coverage import explored_free_cells
from ucmesl_cli.estimation.victims import match_confirmations

if TYPE_CHECKING:
    from ucmesl_cli.mission.mission import Mission

REWARD_TERMS = ("victim", "coverage", "hazard", "collision", "energy")
"""The five terms of Eq. 1, in order (hazard, collision and energy are subtracted)."""


def reward_terms(cfg: RewardConfig, *, new_victims: np.ndarray, new_cells: np.ndarray,
                 hazard: np.ndarray, collided: np.ndarray, v: np.ndarray,
                 omega: np.ndarray) -> dict[str, np.ndarray]:
    """The (B,) magnitude of each term of Eq. 1 (all >= 0 for valid inputs).

    Args:
        cfg: the reward constants.
        new_victims: (B,) true victims newly confirmed this step.
        new_cells: (B,) ground-truth free cells newly explored this step.
        hazard: (B,) c_haz at the robot's position.
        collided: (B,) bool, a collision this step.
        v: (B,) applied linear speed in m/s.
        omega: (B,) applied angular speed in rad/s.
    """
    return {
        "victim": cfg.r_victim * np.asarray(new_victims, dtype=np.float64),  # Eq. 2
        "coverage": cfg.xi * np.asarray(new_cells, dtype=np.float64),  # Eq. 3
        "hazard": cfg.zeta * np.asarray(hazard, dtype=np.float64),  # Eq. 4
        "collision": cfg.r_collision * np.asarray(collided, dtype=np.float64),  # Eq. 5
        "energy": (cfg.lambda_v * np.abs(np.asarray(v, dtype=np.float64))  # Eq. 6
                   + cfg.lambda_omega * np.abs(np.asarray(omega, dtype=np.float64))),
    }


def combine_terms(terms: dict[str, np.ndarray]) -> np.ndarray:
    """Eq. 1: victim + coverage - hazard - collision - energy, (B,)."""
    return (terms["victim"] + terms["coverage"] - terms["hazard"] - terms["collision"]
            - terms["energy"])


def mission_reward(cfg: RewardConfig, *, new_victims: np.ndarray, new_cells: np.ndarray,
                   hazard: np.ndarray, collided: np.ndarray, v: np.ndarray,
                   omega: np.ndarray) -> np.ndarray:
    """r(s_t, a_t) of Eq. 1 for a batch of transitions, (B,) float64.

    Args: as :func:`reward_terms`.
    """
    return combine_terms(reward_terms(cfg, new_victims=new_victims, new_cells=new_cells,
                                      hazard=hazard, collided=collided, v=v, omega=omega))


class MissionReward:
    """Eq. 1-6 along a running Mission: call :meth:`reset` after ``Mission.reset``, then
    :meth:`step` after every ``Mission.step``.

    Args:
        cfg: the reward constants (``cfg.reward``).
        match_radius: metres within which a confirmation counts for a true victim.
    """

    def __init__(self, cfg: RewardConfig, match_radius: float) -> None:
        self.cfg = cfg
        self.match_radius = float(match_radius)
        self.explored = np.zeros(0, dtype=np.int64)
        """(B,) |F_explored| at the last step."""
        self.victims = np.zeros(0, dtype=np.int64)
        """(B,) true victims confirmed so far."""
        self.returns = np.zeros(0)
        """(B,) undiscounted sum of the rewards so far."""
        self._confirmed: list[tuple[int, float, float, float]] = []
        self._true_victims: list[np.ndarray] = []

    def reset(self, mission: Mission) -> None:
        """Start counting from the mission's current (first) step, in every slot."""
        self.explored = explored_free_cells(mission.belief.occ)
        self.victims = np.zeros(mission.n, dtype=np.int64)
        self.returns = np.zeros(mission.n)
        self._confirmed = []
        self._true_victims = [np.asarray(w.victims, dtype=np.float64).reshape(-1, 2)
                              for w in mission.worlds]

    def reset_rows(self, mission: Mission, rows: np.ndarray) -> None:
        """Start counting anew in the slots ``rows`` (just restarted by
        ``Mission.reset_slots``); the other slots' counts go on."""
        idx = np.asarray(rows, dtype=np.int64).reshape(-1)
        gone = set(idx.tolist())
        self.explored[idx] = explored_free_cells(mission.belief.occ)[idx]
        self.victims[idx] = 0
        self.returns[idx] = 0.0
        self._confirmed = [c for c in self._confirmed if c[0] not in gone]
        for b in idx.tolist():
            self._true_victims[b] = np.asarray(mission.worlds[b].victims,
                                               dtype=np.float64).reshape(-1, 2)

    def _new_victims(self, confirmations: list[tuple[int, float, float, float]]) -> np.ndarray:
        if not confirmations:
            return np.zeros_like(self.victims)
        self._confirmed.extend(confirmations)
        match = match_confirmations(self._confirmed, self._true_victims, self.match_radius)
        found = np.array([int(np.isfinite(ft).sum()) for ft in match.found_time],
                         dtype=np.int64)
        new = found - self.victims
        self.victims = found
        return new

    def step(self, mission: Mission, info: dict[str, Any],
             active: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The (B,) reward of the step just taken and its (B,) terms.

        Args:
            mission: the mission after ``step``.
            info: the info dict ``Mission.step`` returned.
            active: (B,) bool, the episodes that were still running before the step;
                finished episodes get 0.
        """
        active = np.asarray(active, dtype=bool)
        explored = explored_free_cells(mission.belief.occ)
        new_cells = np.maximum(explored - self.explored, 0)
        self.explored = explored
        action = np.asarray(info["action"], dtype=np.float64).reshape(-1, 2)
        terms = reward_terms(self.cfg, new_victims=self._new_victims(list(info["confirmations"])),
                             new_cells=new_cells, hazard=info["true_hazard"],
                             collided=info["collided"], v=action[:, 0], omega=action[:, 1])
        terms = {k: np.where(active, t, 0.0) for k, t in terms.items()}
        reward = combine_terms(terms)
        self.returns += reward
        return reward, terms


__all__ = ["MissionReward", "REWARD_TERMS", "combine_terms", "mission_reward", "reward_terms"]
