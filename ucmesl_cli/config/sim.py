"""The simulated world: robot, episode, environment families, sensing degradation, comms,
LiDAR, detectors, odometry and hazard fields (Sec. 3.1, 4.4-4.5, 5.1, 5.3, 7.1-7.3,
App. A.6-A.7).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ucmesl_cli.config.errors import ConfigError

FAMILIES = ("rubble", "flood", "urban")
"""The environment families of Sec. 7.1, in table order."""
DEGRADATION_LEVELS = ("none", "low", "medium", "high")
"""The sensing degradation levels of Sec. 7.2, cleanest first."""


@dataclass
class RobotConfig:
    """The differential-drive UGV (Sec. 5.1, 7, App. A.7)."""

    v_max: float = 0.5
    """Maximum linear speed in m/s (Sec. 5.1)."""
    omega_max: float = 1.0
    """Maximum angular speed in rad/s (Sec. 5.1)."""
    length: float = 0.6
    """Footprint length along the heading in m (Sec. 7, App. A.7)."""
    width: float = 0.4
    """Footprint width in m (Sec. 7, App. A.7)."""
    mass: float = 20.0
    """Body mass in kg for the contact solver (ours; only contact response depends on it)."""
    battery_capacity: float = 20.0
    """E_max of Eq. 7 in the energy units of Eq. 6 (ours: a full-speed 600 s mission uses ~90%)."""
    idle_drain: float = 0.0005
    """Per-step drain of sensors and compute in Eq. 6 energy units (ours)."""


@dataclass
class EpisodeConfig:
    """Episode horizon and the early terminations of Sec. 5.3."""

    t_max: float = 600.0
    """Mission time budget T_max in s (Sec. 5.3, Eq. 8)."""
    dt: float = 0.1
    """Control period in s: 10 Hz (Sec. 5.3, App. A.4)."""
    physics_substeps: int = 2
    """pymunk sub-steps per control step (ours; keeps contacts stable at 0.1 s)."""
    max_collisions: int = 3
    """Terminate on this many collisions inside the window (Sec. 5.3: "3+ collisions in 60 s")."""
    collision_window: float = 60.0
    """Window for the collision termination in s (Sec. 5.3)."""
    stuck_time: float = 30.0
    """Terminate when the robot has been stuck longer than this, in s (Sec. 5.3)."""
    stuck_radius: float = 0.25
    """Stuck means moving less than this many metres over stuck_time (ours)."""
    hazard_budget: float = 120.0
    """Safety budget: terminate when the integral of the harmful part of c_haz (heat, gas,
    unstable ground; not water) over time exceeds this, in s (ours; Sec. 5.3): a mean of 0.2
    over T_max, above Table 1's mean hazards of 0.06-0.14 (PAPER-NOTES 13)."""


@dataclass
class FamilyConfig:
    """One environment family (Sec. 7.1, App. A.6). Unused fields keep defaults."""

    name: str = "rubble"
    """Family name."""
    size: tuple[float, float] = (15.0, 20.0)
    """Arena width x height in m (App. A.6)."""
    n_rooms: tuple[int, int] = (3, 8)
    """Rooms (rubble, urban) or tunnel branches (flood), inclusive range (App. A.6)."""
    n_victims: tuple[int, int] = (1, 4)
    """Victims per scenario, inclusive range (App. A.6)."""
    n_hazards: tuple[int, int] = (0, 3)
    """Hazard sources in all, inclusive range (App. A.6)."""
    n_dynamic: tuple[int, int] = (0, 0)
    """Dynamic obstacles, inclusive range (App. A.6)."""
    comms_outages: bool = False
    """Whether the Sec. 7.3 outage process runs (App. A.6)."""
    lidar_max_range: float = 10.0
    """Maximum LiDAR range at the baseline condition in m (App. A.6)."""
    lidar_noise_floor: float = 0.0
    """Lower bound on the range noise sigma in m (Sec. 7.1: flood noise 0.12 m)."""
    odometry_drift: str = "moderate"
    """Odometry drift model: "moderate" or "high" (App. A.6)."""
    doorway_block_fraction: float = 0.0
    """Fraction of doorways blocked by rubble (Sec. 7.1: 20% in rubble)."""
    rubble_per_room: tuple[int, int] = (0, 0)
    """Rubble piles per room, inclusive range (Sec. 7.1: 2-5 in rubble)."""
    heat_pockets: tuple[int, int] = (0, 0)
    """Heat pockets, inclusive range (Sec. 7.1: up to 2 in rubble)."""
    heat_intensity: tuple[float, float] = (0.4, 0.9)
    """Peak c_haz of a heat pocket (Sec. 7.1)."""
    heat_radius: tuple[float, float] = (2.5, 4.0)
    """Radius (std) range of a heat pocket in m (ours: broad enough that h_t, a 2 m mean,
    reaches Rule 1's 0.75 inside a strong pocket, PAPER-NOTES 12; per family, since the same
    pocket covers a third of the 15 x 20 m rubble arena and a tenth of the urban block)."""
    unstable_zones: tuple[int, int] = (0, 0)
    """Unstable (structural) zones, inclusive range (Sec. 7.1: 0-1 in rubble)."""
    plume_sources: tuple[int, int] = (0, 0)
    """Toxic gas plume sources, inclusive range (Sec. 7.1: 0-2 in urban)."""
    water_depth: tuple[float, float] = (0.0, 0.0)
    """Water depth range in m (Sec. 7.1: [0, 0.3] in flood)."""
    reflective_fraction: float = 0.0
    """Fraction of wall segments that are reflective and return false ranges (Sec. 7.1; ours)."""
    roof_collapse_fraction: float = 0.0
    """Fraction of the indoor area under collapsed roof debris (Sec. 7.1: urban; ours)."""
    terrain_roughness: float = 0.0
    """Irregular terrain: std of the speed factor from surface-normal variation (Sec. 7.1; ours)."""
    distractors: tuple[int, int] = (2, 4)
    """Detector distractors per modality, inclusive range: the sources of false positives
    (warm debris, settling rubble, human-shaped clutter, decaying matter; ours, Sec. 4.4)."""


def _rubble() -> FamilyConfig:
    return FamilyConfig(
        name="rubble", size=(15.0, 20.0), n_rooms=(3, 8), n_victims=(1, 4), n_hazards=(0, 3),
        n_dynamic=(0, 0), comms_outages=False, lidar_max_range=10.0, odometry_drift="moderate",
        doorway_block_fraction=0.2, rubble_per_room=(2, 5), heat_pockets=(0, 2),
        heat_intensity=(0.4, 0.9), heat_radius=(2.0, 3.0), unstable_zones=(0, 1))


def _flood() -> FamilyConfig:
    return FamilyConfig(
        name="flood", size=(50.0, 10.0), n_rooms=(3, 6), n_victims=(1, 3), n_hazards=(0, 2),
        n_dynamic=(0, 0), comms_outages=False, lidar_max_range=4.0, lidar_noise_floor=0.12,
        odometry_drift="high", heat_pockets=(0, 0), plume_sources=(0, 2),
        water_depth=(0.0, 0.3), reflective_fraction=0.15, distractors=(2, 4))


def _urban() -> FamilyConfig:
    return FamilyConfig(
        name="urban", size=(30.0, 30.0), n_rooms=(4, 10), n_victims=(1, 5), n_hazards=(0, 4),
        n_dynamic=(0, 3), comms_outages=True, lidar_max_range=8.0, odometry_drift="moderate",
        rubble_per_room=(0, 2), heat_pockets=(0, 2), plume_sources=(0, 2),
        roof_collapse_fraction=0.15, terrain_roughness=0.1, distractors=(3, 6))


@dataclass
class ScenarioConfig:
    """The three environment families (Sec. 7.1, App. A.6)."""

    rubble: FamilyConfig = field(default_factory=_rubble)
    """Collapsed rubble structures."""
    flood: FamilyConfig = field(default_factory=_flood)
    """Flooded tunnels and subway corridors."""
    urban: FamilyConfig = field(default_factory=_urban)
    """War-damaged urban blocks / industrial plants."""

    def family(self, name: str) -> FamilyConfig:
        """The config of family ``name``; raises ConfigError naming the valid ones."""
        if name not in FAMILIES:
            raise ConfigError(f"unknown family {name!r}; choose one of {', '.join(FAMILIES)}")
        return getattr(self, name)


@dataclass
class DegradationLevel:
    """One row of the Sec. 7.2 degradation table."""

    lidar_dropout: float
    """LiDAR per-ray dropout probability p_d (Sec. 7.2)."""
    range_noise: float
    """LiDAR range noise sigma in m (Sec. 7.2)."""
    victim_fp_rate: float
    """Victim-detector false-positive rate (Sec. 7.2)."""


@dataclass
class DegradationConfig:
    """The four sensing degradation levels of Sec. 7.2."""

    none: DegradationLevel = field(default_factory=lambda: DegradationLevel(0.00, 0.02, 0.05))
    """Clean (Sec. 7.2)."""
    low: DegradationLevel = field(default_factory=lambda: DegradationLevel(0.10, 0.05, 0.10))
    """Low; the baseline condition of Table 1 (Sec. 7.2, 7.6)."""
    medium: DegradationLevel = field(default_factory=lambda: DegradationLevel(0.20, 0.10, 0.18))
    """Medium (Sec. 7.2)."""
    high: DegradationLevel = field(default_factory=lambda: DegradationLevel(0.30, 0.18, 0.30))
    """High (Sec. 7.2)."""
    reference_level: str = "low"
    """Level whose FP rate the per-modality rates of Sec. 4.4 are quoted at (ours; Sec. 7.1)."""
    smoke_visual_loss: float = 0.6
    """Fraction of the visual TP rate lost in dense smoke/dust (ours; Sec. 4.4 "degraded")."""

    def level(self, name: str) -> DegradationLevel:
        """The row for ``name``; raises ConfigError naming the valid ones."""
        if name not in DEGRADATION_LEVELS:
            raise ConfigError(
                f"unknown degradation level {name!r}; choose one of {', '.join(DEGRADATION_LEVELS)}")
        return getattr(self, name)

    def fp_scale(self, name: str) -> float:
        """Factor applied to each modality's FP rate at level ``name``."""
        return self.level(name).victim_fp_rate / self.level(self.reference_level).victim_fp_rate


@dataclass
class CommsConfig:
    """The semi-Markov communications model of Sec. 7.3."""

    outage_mu: float = 4.1
    """log-mean of the outage duration, LogNormal(4.1, 0.5) s (Sec. 7.3)."""
    outage_sigma: float = 0.5
    """log-std of the outage duration (Sec. 7.3)."""
    available_mu: float = 5.3
    """log-mean of the available duration, LogNormal(5.3, 0.4) s (Sec. 7.3)."""
    available_sigma: float = 0.4
    """log-std of the available duration (Sec. 7.3)."""
    outage_rate: float | None = None
    """If set, outages start at this rate (1/s) while available (Sec. 5.3 randomisation)."""


@dataclass
class LidarConfig:
    """The 2-D LiDAR (App. A.7)."""

    n_rays: int = 180
    """Rays per scan (App. A.7)."""
    fov: float = 3.141592653589793
    """Field of view in rad, centred on the heading (ours: 180 rays at 1 deg, Sec. 5.5's +-90 deg arc)."""
    reflective_false_rate: float = 0.5
    """Probability that a ray hitting a reflective surface returns a false range (ours)."""
    false_return_rate: float = 0.01
    """Per-ray spurious short return probability at noise 0.1 m, scaled with noise (ours)."""


@dataclass
class DetectorConfig:
    """Detector-level victim and hazard sensors (Sec. 4.4, 4.5)."""

    rate_hz: float = 1.0
    """Detector decision rate; FP/TP rates are per decision (ours)."""
    thermal_delta_t: float = 2.0
    """Thermal detection threshold: temperature elevation above ambient in C (Sec. 4.4)."""
    thermal_fp: float = 0.08
    """Thermal false-positive rate alpha_th (Sec. 4.4)."""
    thermal_tp: float = 0.85
    """Thermal true-positive rate within range and line of sight (ours)."""
    thermal_range: float = 6.0
    """Thermal camera usable range in m (ours)."""
    acoustic_fp: float = 0.12
    """Acoustic false-positive rate alpha_ac (Sec. 4.4)."""
    acoustic_tp: float = 0.70
    """Acoustic true-positive rate at zero range (ours)."""
    acoustic_range: float = 8.0
    """Acoustic range in m (ours)."""
    acoustic_occluded: float = 0.1
    """Factor on the acoustic detection probability without line of sight: a wall in between
    attenuates strongly (ours; Sec. 4.4)."""
    visual_tp: float = 0.78
    """Visual true-positive rate beta_vis under 5 m in clean air (Sec. 4.4)."""
    visual_range: float = 5.0
    """Visual detection range in m (Sec. 4.4)."""
    visual_fp: float = 0.05
    """Visual false-positive rate (ours: the Sec. 7.2 clean-level FP)."""
    co2_threshold: float = 0.15
    """Normalised CO2 elevation that counts as a detection (ours)."""
    co2_fp: float = 0.05
    """CO2 false-positive rate (ours)."""
    co2_diffusion: float = 1.5
    """Length scale of a victim's CO2 plume in m, along free paths (ours; ``sim.geodesic``)."""
    bearing_noise: float = 0.1
    """Std of a detection's bearing in rad (ours)."""
    range_noise_frac: float = 0.1
    """Std of a detection's range as a fraction of the range (ours)."""
    gas_noise: float = 0.03
    """Std of a point gas reading (ours)."""
    thermal_map_range: float = 4.0
    """Range within which thermal hazard readings are projected onto the map (ours)."""


@dataclass
class OdometryConfig:
    """Wheel odometry and IMU drift models (App. A.6: moderate / high)."""

    moderate_trans: float = 0.02
    """Moderate: std of the translational slip, as a fraction of distance (ours)."""
    moderate_rot: float = 0.01
    """Moderate: std of the rotational error, rad per rad turned (ours)."""
    high_trans: float = 0.05
    """High: translational slip fraction (ours)."""
    high_rot: float = 0.03
    """High: rotational error per rad (ours)."""
    water_slip: float = 0.5
    """Extra slip fraction per metre of water depth (Sec. 7.1 wheel-slip model; ours)."""
    gyro_noise: float = 0.005
    """IMU gyro noise in rad/s (ours)."""
    gyro_bias: float = 0.001
    """Std of the per-episode gyro bias in rad/s (ours)."""


@dataclass
class HazardConfig:
    """Hazard fields h(p, t) in [0, 1] (Sec. 3.1, 4.5)."""

    gas_diffusion: float = 0.005
    """Plume spread growth in m^2/s (ours; Sec. 3.1 "hazard diffusion")."""
    gas_radius0: float = 2.0
    """Initial plume std in m (ours; broad for the same reason as a family's heat_radius)."""
    gas_peak: tuple[float, float] = (0.5, 1.0)
    """Peak concentration of a plume source (ours)."""
    water_hazard_depth: float = 0.3
    """Water depth that counts as c_haz = 1 (ours; Sec. 5.3 "0-0.3 m")."""
    water_hazard_weight: float = 0.15
    """Weight of water in the composite hazard (ours: calibrated so Frontier+PID's mean flood
    c_haz lands near Table 1, docs/calibration.md)."""
    unstable_radius: tuple[float, float] = (1.0, 2.0)
    """Radius of an unstable zone in m (ours)."""
    unstable_intensity: float = 0.7
    """c_haz inside an unstable zone (ours)."""
    water_drag: float = 2.0
    """Speed lost per metre of water depth as a fraction (ours: 0.3 m halves speed with 1.67)."""
    ambient_temp: float = 20.0
    """Ambient temperature in C (ours)."""
    victim_temp_delta: float = 8.0
    """Surface temperature elevation of a victim in C (ours)."""
