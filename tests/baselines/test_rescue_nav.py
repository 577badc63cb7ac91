"""RescueNav: the gymnasium env passes check_env; the vector form auto-resets like SB3 wants."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ucmesl_cli.envs  # noqa: F401  (registers the id)
from ucmesl_cli import seeds
from ucmesl_cli.baselines.rescue_nav import (
    ENV_ID,
    RescueNav,
    RescueNavVec,
    ScenarioSampler,
    to_velocity,
)
from ucmesl_cli.config import FAMILIES, load_config
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.sim.batch import Sensing


@pytest.fixture(scope="module")
def short_cfg():
    """Smoke with 1 s episodes (10 control steps)."""
    return load_config("smoke", overrides={"episode": {"t_max": 1.0}})


def test_check_env_on_registered_env():
    env = gym.make(ENV_ID, preset="smoke")
    assert isinstance(env.unwrapped, RescueNav)
    check_env(env.unwrapped, skip_render_check=True)


def test_action_mapping():
    out = to_velocity(np.array([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.5], [3.0, -2.0]]), 0.5, 1.0)
    np.testing.assert_allclose(out, [[0.0, -1.0], [0.5, 1.0], [0.25, 0.5], [0.5, -1.0]])


def test_time_limit_is_truncation(short_cfg):
    env = RescueNav(short_cfg)
    obs, info = env.reset(seed=5)
    assert obs.shape == (OBS_DIM,) and obs.dtype == np.float32
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated) and steps < 20:
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0]))
        steps += 1
        assert np.isfinite(reward)
    assert (steps, terminated, truncated, info["termination"]) == (10, False, True, "time_up")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0.0, 0.0]))


def test_empty_battery_is_termination(short_cfg):
    cfg = load_config("smoke", overrides={"robot": {"battery_capacity": 1e-6}})
    env = RescueNav(cfg)
    env.reset(seed=1)
    _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
    assert (terminated, truncated, info["termination"]) == (True, False, "battery")


def test_vector_env_steps_and_resets_each_sub_mission(short_cfg):
    venv = RescueNavVec(short_cfg, 2, seed=3)
    obs = venv.reset()
    assert obs.shape == (2, OBS_DIM) and obs.dtype == np.float32
    mission = venv.mission
    assert mission.n == 2  # one batched Mission, a slot per sub-mission
    first = list(venv._backing.scenarios)
    for step in range(1, 11):
        obs, rewards, dones, infos = venv.step(np.zeros((2, 2), dtype=np.float32))
        assert rewards.shape == (2,) and np.isfinite(rewards).all()
        assert dones.all() == (step == 10) and dones.any() == (step == 10)
    assert venv.mission is mission  # slots restart inside the running Mission
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (OBS_DIM,)
        assert info["victims"] >= 0 and info["termination"] == "time_up"
        assert venv._backing.scenarios[i] != first[i]  # a fresh episode was started
    np.testing.assert_array_equal(mission.t, 0.0)
    assert not mission.done.any()
    # the new episodes run on
    _, _, dones, _ = venv.step(np.zeros((2, 2), dtype=np.float32))
    assert not dones.any()


def test_restarting_one_slot_leaves_the_other_running(short_cfg):
    venv = RescueNavVec(short_cfg, 2, seed=4)
    venv.reset()
    for _ in range(4):
        venv.step(np.zeros((2, 2), dtype=np.float32))
    backing = venv._backing
    pose_before = backing.mission.sim.pose[1].copy()
    backing.reward.returns[:] = [1.5, 2.5]
    new = ScenarioSampler.for_slot(short_cfg, 99, 0).draw()
    obs = backing.start([0], [new])
    assert obs.shape == (1, OBS_DIM)
    mission = backing.mission
    np.testing.assert_allclose(mission.t, [0.0, 0.4])
    np.testing.assert_array_equal(mission.sim.pose[1], pose_before)
    assert mission.worlds[0].seed == new.world_seed
    np.testing.assert_array_equal(mission.sim.pose[0], mission.worlds[0].start_pose)
    assert backing.reward.returns.tolist() == [0.0, 2.5]
    # slot 1 reaches T_max six steps later, slot 0 runs on
    for step in range(1, 7):
        _, _, dones, infos = venv.step(np.zeros((2, 2), dtype=np.float32))
        assert dones.tolist() == [False, step == 6]
    assert infos[1]["termination"] == "time_up"
    np.testing.assert_allclose(mission.t, [0.6, 0.0])


def test_scenarios_randomise_families_and_stay_in_training_range(smoke_cfg):
    sampler = ScenarioSampler.for_slot(smoke_cfg, 0, 0)
    draws = [sampler.draw() for _ in range(60)]
    assert {d.family for d in draws} == set(FAMILIES)
    base = smoke_cfg.evaluation.train_seed_base
    assert all(base <= d.world_seed < base + seeds.SEED_SPAN for d in draws)
    assert all(d.world_seed < smoke_cfg.evaluation.eval_seed_base for d in draws)
    me = smoke_cfg.map_elites
    for d in draws:
        fam = smoke_cfg.scenarios.family(d.family)
        assert isinstance(d.sensing, Sensing) and len(d.sensing) == 1
        assert me.train_dropout[0] <= d.sensing.dropout[0] <= me.train_dropout[1]
        assert fam.lidar_noise_floor <= d.sensing.noise[0] <= max(me.train_noise[1],
                                                                  fam.lidar_noise_floor)
        assert d.sensing.max_range[0] == fam.lidar_max_range
    # another slot draws other scenarios; the same slot and seed the same ones
    other = ScenarioSampler.for_slot(smoke_cfg, 0, 1).draw()
    assert other.world_seed != draws[0].world_seed
    assert ScenarioSampler.for_slot(smoke_cfg, 0, 0).draw() == draws[0]
