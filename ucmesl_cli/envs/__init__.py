"""Reinforcement-learning environments over the rescue mission (registered with gymnasium)."""

from gymnasium.envs.registration import register, registry

if "ucmesl/RescueNav-v0" not in registry:
    register(id="ucmesl/RescueNav-v0", entry_point="ucmesl_cli.envs.rescue_nav:RescueNav")
