"""The rgb_array render mode of both environments: check_env with its render checks, and a
frame of the right shape that shows the world, the robot and g_t."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from matplotlib.colors import to_rgb

import ucmesl_cli.envs  # noqa: F401  (registers the ids)
from tests.selectors.learned_helpers import save_crafted
from ucmesl_cli.baselines.rescue_nav import RescueNav
from ucmesl_cli.mission.render import FRAME_SIZE, ROBOT_COLOUR

RED = np.array(to_rgb(ROBOT_COLOUR)) * 255


def _check_frame(frame: np.ndarray) -> None:
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.shape == (*FRAME_SIZE, 3)
    assert (frame.min(axis=2) < 200).mean() > 0.05, "the frame is nearly blank"
    robot = np.all(np.abs(frame.astype(float) - RED) < 12, axis=2)
    assert robot.sum() >= 10, "the robot's marker is not in the frame"


def test_rescue_nav_rgb_array_passes_check_env_and_draws_the_robot():
    env = gym.make("ucmesl/RescueNav-v0", preset="smoke", render_mode="rgb_array")
    assert env.metadata["render_modes"] == ["rgb_array"]
    check_env(env.unwrapped)  # with the render checks: spec.make(render_mode=...) and render()
    env.reset(seed=3)
    first = env.render()
    _check_frame(first)
    for _ in range(3):
        env.step(np.array([1.0, 0.0], dtype=np.float32))
    later = env.render()
    _check_frame(later)
    assert later.shape == first.shape
    assert np.any(later != first)  # the clock in the title and the path moved on
    env.close()


def test_skill_select_rgb_array_passes_check_env_and_draws_the_robot(tmp_path):
    archive = save_crafted(tmp_path / "skills.h5")
    env = gym.make("ucmesl/SkillSelect-v0", archive=str(archive), render_mode="rgb_array")
    check_env(env.unwrapped)
    env.reset(seed=1)
    env.step(0)
    _check_frame(env.render())
    env.close()


def test_no_render_mode_renders_nothing_and_unknown_modes_are_refused():
    env = RescueNav(preset="smoke")
    assert env.render() is None
    with pytest.raises(ValueError, match="rgb_array"):
        RescueNav(preset="smoke", render_mode="human")
