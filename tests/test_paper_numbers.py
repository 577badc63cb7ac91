"""The paper preset against the numbers printed in the paper.

Every expected value below is a literal copied from the paper (section, equation or table
named in each test), never read from ``ucmesl_cli.config``: changing a default breaks a test.
"""

from __future__ import annotations

import pytest

from ucmesl_cli.config import load_config


@pytest.fixture(scope="module")
def cfg():
    return load_config("paper")


def test_neat_and_loop_app_a4(cfg):
    """App. A.4 table (and Alg. 1 / Sec. 5.3 for the same values)."""
    n, me = cfg.neat, cfg.map_elites
    assert n.population == 80
    assert n.p_weight == 0.8
    assert n.sigma_weight == 0.02
    assert n.p_add_node == 0.03
    assert n.p_add_conn == 0.05
    assert n.p_del_conn == 0.01
    assert n.p_crossover == 0.2
    assert n.activation == "tanh"
    assert me.temperature == 1.5
    assert me.iterations == 5000
    assert me.episodes_per_eval == 12
    assert cfg.episode.t_max == 600.0
    assert cfg.episode.dt == 0.1  # 10 Hz
    assert cfg.steps_per_episode == 6000
    assert me.log_every == 100  # Alg. 1 line 19


def test_descriptor_grid_app_a2(cfg):
    assert tuple(cfg.descriptor.grid) == (10, 10, 8)  # 800 cells


def test_descriptor_percentiles_app_a1(cfg):
    d = cfg.descriptor
    assert tuple(d.rho_range) == (0.003, 0.52)
    assert tuple(d.eta_range) == (0.041, 0.89)
    assert tuple(d.kappa_range) == (1.02, 8.74)
    assert d.pilot_episodes == 1000


def test_safety_layer_app_a3(cfg):
    s = cfg.safety
    assert s.d_min == 0.20
    assert s.h_crit == 0.75
    assert s.h_scale == 0.50
    assert s.omega_esc_max == 0.8
    assert s.b_min == 0.15
    assert s.d_near == 0.25
    assert s.n_near == 3


@pytest.mark.parametrize("level, dropout, noise, fp", [
    ("none", 0.00, 0.02, 0.05),
    ("low", 0.10, 0.05, 0.10),
    ("medium", 0.20, 0.10, 0.18),
    ("high", 0.30, 0.18, 0.30),
])
def test_degradation_table_sec_7_2(cfg, level, dropout, noise, fp):
    row = cfg.degradation.level(level)
    assert (row.lidar_dropout, row.range_noise, row.victim_fp_rate) == (dropout, noise, fp)


def test_reward_constants_eq_2_to_6(cfg):
    r = cfg.reward
    assert r.r_victim == 10.0  # Eq. 2
    assert r.xi == 0.01  # Eq. 3
    assert r.zeta == 0.5  # Eq. 4
    assert r.r_collision == 5.0  # Eq. 5 (PAPER-NOTES 6: the sign sits in Eq. 1)
    assert r.lambda_v == 0.005  # Eq. 6
    assert r.lambda_omega == 0.002  # Eq. 6
    assert r.gamma == 0.995  # Sec. 3.1


def test_quality_weights_sec_5_2_2(cfg):
    q = cfg.quality
    assert tuple(q.weights) == (5.0, 1.0, 2.0, 0.5, 3.0)
    assert q.alpha == 0.002
    assert q.energy_lambda == 0.4
    assert q.near_miss_beta == 0.3
    assert (cfg.maps.known_hi, cfg.maps.known_lo) == (0.67, 0.33)


def test_selector_sec_5_4_2_and_app_a5(cfg):
    s = cfg.selector
    # Sec. 5.4.2 rules
    assert s.h_crit == 0.75
    assert s.b_min == 0.15
    assert s.v_approach == 0.70
    assert s.v_confirm == 0.40
    assert s.h_search == 0.55
    assert s.h_search_hazard == 0.40
    assert s.eta_search == 0.65
    assert tuple(s.default_descriptor) == (0.3, 0.5, 0.5)
    # App. A.5 table
    assert tuple(s.hidden) == (64, 64)
    assert s.total_steps == 3_000_000
    assert s.learning_rate == 3e-4
    assert s.clip == 0.20
    assert s.ent_coef == 0.01
    assert s.gae_lambda == 0.95
    assert s.gamma == 0.995
    assert s.n_steps == 2048
    assert s.batch_size == 256
    assert s.n_epochs == 10
    assert s.p_stay == 0.70
    assert s.dwell_time == 15.0


def test_comms_sec_7_3(cfg):
    c = cfg.comms
    assert (c.outage_mu, c.outage_sigma) == (4.1, 0.5)
    assert (c.available_mu, c.available_sigma) == (5.3, 0.4)


def test_training_randomisation_sec_5_3(cfg):
    me = cfg.map_elites
    assert tuple(me.train_dropout) == (0.0, 0.3)
    assert tuple(me.train_noise) == (0.0, 0.15)
    assert tuple(me.train_outage_rate) == (0.0, 0.05)


def test_robot_sec_5_1_and_app_a7(cfg):
    assert (cfg.robot.v_max, cfg.robot.omega_max) == (0.5, 1.0)
    assert (cfg.robot.width, cfg.robot.length) == (0.4, 0.6)
    assert cfg.lidar.n_rays == 180


# App. A.6: arena (m), rooms/branches, victims, hazard sources, dynamic obstacles, comms
# outages, max LiDAR range at the baseline (m), odometry drift model.
@pytest.mark.parametrize("family, size, rooms, victims, hazards, dynamic, comms, lidar, drift", [
    ("rubble", (15.0, 20.0), (3, 8), (1, 4), (0, 3), (0, 0), False, 10.0, "moderate"),
    ("flood", (50.0, 10.0), (3, 6), (1, 3), (0, 2), (0, 0), False, 4.0, "high"),
    ("urban", (30.0, 30.0), (4, 10), (1, 5), (0, 4), (0, 3), True, 8.0, "moderate"),
])
def test_family_table_app_a6(cfg, family, size, rooms, victims, hazards, dynamic, comms, lidar,
                             drift):
    f = cfg.scenarios.family(family)
    assert tuple(f.size) == size
    assert tuple(f.n_rooms) == rooms
    assert tuple(f.n_victims) == victims
    assert tuple(f.n_hazards) == hazards
    assert tuple(f.n_dynamic) == dynamic
    assert f.comms_outages is comms
    assert f.lidar_max_range == lidar
    assert f.odometry_drift == drift
