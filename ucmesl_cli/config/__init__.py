"""Every number of the paper, as dataclasses, with presets and TOML overrides.

Each field carries a one-line docstring naming where the value comes from ("Sec." and "Eq."
refer to the UC-MESL paper; "ours" marks a value the paper leaves open, recorded in
``docs/deviations.md``). Library code receives these dataclasses, or plain keyword arguments
taken from them; the whole resolved config is written into every output file.

One module per part of the system, each holding the sections its code reads:

* ``sim``: the robot, the episode horizon and terminations, the environment families,
  sensing degradation, comms, LiDAR, detectors, odometry and hazard fields; ``FAMILIES``
  and ``DEGRADATION_LEVELS``.
* ``estimation``: the maps and the SLAM backend.
* ``mission``: the per-step reward and the safety layer.
* ``skills``: NEAT genomes and variation.
* ``qd``: the quality objective, the behaviour descriptor and its normalisation, MAP-Elites.
* ``selector``: the rule and learned selectors.
* ``baselines``: Frontier + PID, PPO and SAC.
* ``evaluation``: the evaluation protocol.
* ``compute``: batching, workers and the backend.
* ``root``: ``Config``, one field per section (their order is the stored JSON's order of
  fields in every section), and its JSON form (``Config.to_json``).
* ``presets``: the four presets (smoke, quick, lab, paper) as overrides on the defaults.
* ``validate``: every check of a resolved config in one function, since a check may compare
  two sections (``selector.decision_period >= episode.dt``) and the first failing check is
  the one reported.
* ``io``: ``load_config`` (preset, then a TOML file, then a nested dict, with type coercion)
  and ``config_from_json`` (the JSON of an output file, earlier versions in today's keys).
* ``errors``: ``ConfigError``.

Every public name is importable from ``ucmesl_cli.config``.
"""

from __future__ import annotations

from ucmesl_cli.config.baselines import BaselineConfig, FrontierPIDConfig
from ucmesl_cli.config.compute import ComputeConfig
from ucmesl_cli.config.errors import ConfigError
from ucmesl_cli.config.estimation import MapConfig, SlamConfig
from ucmesl_cli.config.evaluation import EvaluationConfig
from ucmesl_cli.config.io import config_from_json, load_config
from ucmesl_cli.config.mission import RewardConfig, SafetyConfig
from ucmesl_cli.config.presets import PRESETS
from ucmesl_cli.config.qd import DescriptorConfig, MapElitesConfig, QualityConfig
from ucmesl_cli.config.root import Config
from ucmesl_cli.config.selector import SelectorConfig
from ucmesl_cli.config.sim import (
    DEGRADATION_LEVELS,
    FAMILIES,
    CommsConfig,
    DegradationConfig,
    DegradationLevel,
    DetectorConfig,
    EpisodeConfig,
    FamilyConfig,
    HazardConfig,
    LidarConfig,
    OdometryConfig,
    RobotConfig,
    ScenarioConfig,
)
from ucmesl_cli.config.skills import NeatConfig
from ucmesl_cli.config.validate import validate

__all__ = [
    "DEGRADATION_LEVELS",
    "FAMILIES",
    "PRESETS",
    "BaselineConfig",
    "CommsConfig",
    "ComputeConfig",
    "Config",
    "ConfigError",
    "DegradationConfig",
    "DegradationLevel",
    "DescriptorConfig",
    "DetectorConfig",
    "EpisodeConfig",
    "EvaluationConfig",
    "FamilyConfig",
    "FrontierPIDConfig",
    "HazardConfig",
    "LidarConfig",
    "MapConfig",
    "MapElitesConfig",
    "NeatConfig",
    "OdometryConfig",
    "QualityConfig",
    "RewardConfig",
    "RobotConfig",
    "SafetyConfig",
    "ScenarioConfig",
    "SelectorConfig",
    "SlamConfig",
    "config_from_json",
    "load_config",
    "validate",
]
