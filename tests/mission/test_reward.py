"""Eq. 1-6 reward on hand-built transitions (expected values worked out by hand)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ucmesl_cli.config import RewardConfig
from ucmesl_cli.mission.reward import MissionReward, mission_reward, reward_terms

CFG = RewardConfig()  # r_victim 10, xi 0.01, zeta 0.5, r_collision 5, lambda 0.005 / 0.002


def test_each_term_alone_and_together():
    r = mission_reward(
        CFG,
        new_victims=np.array([1, 0, 0, 0, 0, 2]),
        new_cells=np.array([0, 250, 0, 0, 0, 100]),
        hazard=np.array([0.0, 0.0, 0.4, 0.0, 0.0, 0.2]),
        collided=np.array([False, False, False, True, False, True]),
        v=np.array([0.0, 0.0, 0.0, 0.0, 0.5, 0.4]),
        omega=np.array([0.0, 0.0, 0.0, 0.0, -1.0, 0.5]))
    # 0: one victim = 10; 1: 250 cells * 0.01 = 2.5; 2: -0.5 * 0.4 = -0.2; 3: -5 (a penalty,
    # PAPER-NOTES 6); 4: -(0.005 * 0.5 + 0.002 * 1.0) = -0.0045 (|omega|);
    # 5: 20 + 1 - 0.1 - 5 - (0.002 + 0.001) = 15.897
    np.testing.assert_allclose(r, [10.0, 2.5, -0.2, -5.0, -0.0045, 15.897], atol=1e-12)


def test_terms_are_magnitudes_and_use_config():
    cfg = RewardConfig(r_victim=3.0, xi=0.1, zeta=2.0, r_collision=1.0, lambda_v=1.0,
                       lambda_omega=0.5)
    t = reward_terms(cfg, new_victims=np.array([2]), new_cells=np.array([7]),
                     hazard=np.array([0.25]), collided=np.array([True]), v=np.array([-0.2]),
                     omega=np.array([0.4]))
    assert t["victim"][0] == pytest.approx(6.0)
    assert t["coverage"][0] == pytest.approx(0.7)
    assert t["hazard"][0] == pytest.approx(0.5)
    assert t["collision"][0] == pytest.approx(1.0)
    assert t["energy"][0] == pytest.approx(0.2 + 0.2)


class _Occ:
    """Stands in for the OccupancyGrid's incremental explored-free-cell counters."""

    has_free_masks = True

    def __init__(self, counts):
        self.n_known_free = np.array(counts, dtype=np.int64)

    def masks_match(self, masks):
        return True


def _mission(victims, counts):
    return SimpleNamespace(n=len(victims), belief=SimpleNamespace(occ=_Occ(counts)),
                           worlds=[SimpleNamespace(victims=np.asarray(v, dtype=float))
                                   for v in victims])


def _info(action, confirmations=(), collided=(False, False), hazard=(0.0, 0.0)):
    return {"action": np.asarray(action, dtype=float), "confirmations": list(confirmations),
            "collided": np.asarray(collided), "true_hazard": np.asarray(hazard, dtype=float)}


def test_stateful_reward_counts_new_true_victims_and_cells():
    m = _mission(victims=[[[5.0, 5.0], [9.0, 1.0]], [[2.0, 2.0]]], counts=[100, 40])
    rew = MissionReward(CFG, match_radius=1.5)
    rew.reset(m)
    # Step 1: episode 0 explores 30 new cells and confirms its first victim (1.0 m away);
    # episode 1 confirms a place 4 m from its only victim (false: nothing) and collides.
    m.belief.occ.n_known_free[:] = [130, 40]
    r, _ = rew.step(m, _info([[0.0, 0.0], [0.0, 0.0]], [(0, 5.6, 5.8, 0.1), (1, 6.0, 2.0, 0.1)],
                             collided=(False, True)), np.array([True, True]))
    np.testing.assert_allclose(r, [10.0 + 0.3, -5.0])
    # Step 2: a duplicate confirmation of the found victim earns nothing; episode 1 finds
    # its victim at 0.5 m; episode 0 drives at v = 0.5, omega = 0.5 in c_haz 0.1.
    r, _ = rew.step(m, _info([[0.5, 0.5], [0.0, 0.0]], [(0, 5.0, 5.5, 0.2), (1, 2.0, 2.5, 0.2)],
                             hazard=(0.1, 0.0)), np.array([True, True]))
    np.testing.assert_allclose(r, [-(0.05 + 0.0025 + 0.001), 10.0])
    assert rew.victims.tolist() == [1, 1]
    np.testing.assert_allclose(rew.returns, [10.3 - 0.0535, 5.0])


def test_finished_episodes_earn_nothing():
    m = _mission(victims=[[[1.0, 1.0]], [[1.0, 1.0]]], counts=[0, 0])
    rew = MissionReward(CFG, match_radius=1.5)
    rew.reset(m)
    m.belief.occ.n_known_free[:] = [10, 10]
    r, terms = rew.step(m, _info([[0.5, 1.0], [0.5, 1.0]], collided=(True, True),
                                 hazard=(0.5, 0.5)), np.array([True, False]))
    assert r[1] == 0.0 and all(t[1] == 0.0 for t in terms.values())
    assert r[0] == pytest.approx(0.1 - 0.25 - 5.0 - 0.0045)
