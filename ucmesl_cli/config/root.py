"""The whole resolved configuration, one field per section, in the order it is stored."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from ucmesl_cli.config.baselines import BaselineConfig
from ucmesl_cli.config.compute import ComputeConfig
from ucmesl_cli.config.estimation import MapConfig, SlamConfig
from ucmesl_cli.config.evaluation import EvaluationConfig
from ucmesl_cli.config.mission import RewardConfig, SafetyConfig
from ucmesl_cli.config.qd import DescriptorConfig, MapElitesConfig, QualityConfig
from ucmesl_cli.config.selector import SelectorConfig
from ucmesl_cli.config.sim import (
    CommsConfig,
    DegradationConfig,
    DetectorConfig,
    EpisodeConfig,
    HazardConfig,
    LidarConfig,
    OdometryConfig,
    RobotConfig,
    ScenarioConfig,
)
from ucmesl_cli.config.skills import NeatConfig


@dataclass
class Config:
    """The whole resolved configuration."""

    preset: str = "paper"
    """Preset this config started from."""
    seed: int = 0
    """Run seed; every random draw derives from (seed, purpose, index)."""
    robot: RobotConfig = field(default_factory=RobotConfig)
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    scenarios: ScenarioConfig = field(default_factory=ScenarioConfig)
    degradation: DegradationConfig = field(default_factory=DegradationConfig)
    comms: CommsConfig = field(default_factory=CommsConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    detectors: DetectorConfig = field(default_factory=DetectorConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    hazards: HazardConfig = field(default_factory=HazardConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    maps: MapConfig = field(default_factory=MapConfig)
    slam: SlamConfig = field(default_factory=SlamConfig)
    quality: QualityConfig = field(default_factory=QualityConfig)
    descriptor: DescriptorConfig = field(default_factory=DescriptorConfig)
    neat: NeatConfig = field(default_factory=NeatConfig)
    map_elites: MapElitesConfig = field(default_factory=MapElitesConfig)
    selector: SelectorConfig = field(default_factory=SelectorConfig)
    baselines: BaselineConfig = field(default_factory=BaselineConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    compute: ComputeConfig = field(default_factory=ComputeConfig)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready nested dict (tuples become lists)."""
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        """The config as a JSON string, as stored in output files."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @property
    def steps_per_episode(self) -> int:
        """Control steps in a full-length episode."""
        return int(round(self.episode.t_max / self.episode.dt))
