"""Every number of the paper, as dataclasses, with presets and TOML overrides.

Each field carries a one-line docstring naming where the value comes from ("Sec." and "Eq."
refer to the UC-MESL paper; "ours" marks a value the paper leaves open, recorded in
``docs/deviations.md``). Library code receives these dataclasses, or plain keyword arguments
taken from them; the whole resolved config is written into every output file.

Four presets:

* ``smoke``: a whole episode batch in seconds; for tests.
* ``quick``: the README's main job; minutes on a 2-core machine (60 s training episodes).
* ``lab``: the paper's 600 s missions for the selector, the RL baselines and evaluation,
  skills scored on 60 s episodes, budgets sized to about two hours on a 2-core machine.
* ``paper``: the paper's numbers (a cluster job).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ucmesl_cli.errors import UcmeslError

FAMILIES = ("rubble", "flood", "urban")
DEGRADATION_LEVELS = ("none", "low", "medium", "high")
PRESETS = ("smoke", "quick", "lab", "paper")


class ConfigError(UcmeslError, ValueError):
    """A configuration value or file that cannot be used."""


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


@dataclass
class RewardConfig:
    """Per-step reward, Eq. 1-6."""

    r_victim: float = 10.0
    """R_victim per newly confirmed victim (Eq. 2)."""
    xi: float = 0.01
    """Coverage reward per newly explored cell (Eq. 3)."""
    zeta: float = 0.5
    """Hazard penalty weight (Eq. 4)."""
    r_collision: float = 5.0
    """Penalty per collision; Eq. 5 prints -5 inside a subtracted term (PAPER-NOTES 6)."""
    lambda_v: float = 0.005
    """Energy weight on |v| (Eq. 6)."""
    lambda_omega: float = 0.002
    """Energy weight on |omega| (Eq. 6)."""
    gamma: float = 0.995
    """Discount factor (Sec. 3.1)."""


@dataclass
class SafetyConfig:
    """The safety override layer (Sec. 5.5, Eq. 17-18, App. A.3)."""

    d_min: float = 0.20
    """Minimum clearance for emergency stop in m (App. A.3)."""
    h_crit: float = 0.75
    """Critical hazard threshold (App. A.3)."""
    h_scale: float = 0.50
    """Hazard-proportional speed scaling onset (App. A.3)."""
    omega_esc_max: float = 0.8
    """Emergency escape angular rate cap in rad/s (App. A.3)."""
    b_min: float = 0.15
    """Battery low threshold (App. A.3)."""
    d_near: float = 0.25
    """Near-miss LiDAR range threshold in m (App. A.3)."""
    n_near: int = 3
    """Near-miss persistence in consecutive steps (App. A.3)."""
    escape_arc: float = 1.5707963267948966
    """Half-width of the escape heading search arc in rad (Sec. 5.5: +-90 deg)."""
    escape_window: float = 0.2
    """Half-width in rad of the sector whose minimum range scores an escape heading (ours)."""
    energy_speed_fraction: float = 0.5
    """Energy-saving mode caps v and omega at this fraction of the limits (ours; App. A.3)."""
    enabled: bool = True
    """Apply the safety layer in every mission: evaluation, selectors, baselines (Sec. 5.5)."""
    in_evolution: bool = True
    """Evaluate skills behind the safety layer during evolution, as they are deployed (ours)."""


@dataclass
class MapConfig:
    """Occupancy, semantic, victim and hazard maps (Sec. 4.1-4.5)."""

    resolution: float = 0.1
    """Grid cell size r_c in m (Sec. 4.1)."""
    p_occ: float = 0.85
    """Inverse sensor model, occupied (Sec. 4.1)."""
    p_free: float = 0.15
    """Inverse sensor model, free (Sec. 4.1)."""
    known_hi: float = 0.67
    """A cell is explored if p > known_hi ... (Sec. 5.2.2)."""
    known_lo: float = 0.33
    """... or p < known_lo (Sec. 5.2.2)."""
    local_radius: float = 3.0
    """Radius of the local window N(x_t) in m (Sec. 4.2)."""
    hazard_radius: float = 2.0
    """Radius of N_h(x_t) for h_t in m (Sec. 4.5)."""
    victim_clip: tuple[float, float] = (0.02, 0.98)
    """Clip of the victim likelihood (Sec. 4.4)."""
    victim_prior: float = 0.05
    """Uniform prior victim likelihood (ours; Sec. 4.4 "uniform prior")."""
    semantic_classes: tuple[str, ...] = (
        "free", "rubble", "water", "fire_heat", "doorway", "victim")
    """The class set C (Sec. 4.1)."""
    map_update_every: int = 5
    """Integrate a scan into the maps every this many control steps: 2 Hz (ours; speed)."""
    ray_stride: int = 3
    """Integrate every this many rays per scan, interleaved across scans (ours; speed)."""
    infogain_every: int = 20
    """Recompute the information-gain goal every this many control steps (ours; speed)."""


@dataclass
class SlamConfig:
    """The gtsam factor-graph backend (Sec. 4.3)."""

    keyframe_distance: float = 0.5
    """New keyframe after this many metres travelled (ours)."""
    keyframe_angle: float = 0.5
    """... or this many radians turned (ours)."""
    optimize_every: int = 10
    """Run iSAM2 every this many keyframes, or at a loop closure (Sec. 4.3)."""
    loop_closure_radius: float = 1.5
    """Candidate loop closures within this many metres of estimate (ours)."""
    landmark_range: float = 6.0
    """Range within which doorways and debris are observed as landmarks (ours)."""


@dataclass
class QualityConfig:
    """Quality objective Q (Sec. 5.2.2)."""

    weights: tuple[float, float, float, float, float] = (5.0, 1.0, 2.0, 0.5, 3.0)
    """w1..w5 for victim, coverage, risk, energy, collision (Sec. 5.2.2)."""
    alpha: float = 0.002
    """Discovery-time decay in 1/s (Sec. 5.2.2)."""
    energy_lambda: float = 0.4
    """lambda weighting |omega| in S_energy (Sec. 5.2.2)."""
    near_miss_beta: float = 0.3
    """beta weighting near misses in S_collision (Sec. 5.2.2)."""
    near_miss_rearm: float = 0.5
    """Clearance in m the robot must regain, for ``safety.n_near`` steps, before another near
    miss counts (ours; Sec. 5.2.2 defines one near miss, not when the next begins): one
    encounter with an obstacle is one event. At most ``safety.d_near``: re-armed as soon as
    the range is back at d_near (docs/deviations.md, "Near miss")."""
    score_horizon: bool = True
    """Score every episode over its horizon T_max: an episode ended early has its collision
    and near-miss counts scaled to T_max at its own rate, so ending early never raises Q
    (ours; docs/deviations.md, "Episodes that end early")."""
    confirm_detections: int = 2
    """Detections needed to confirm a victim (Sec. 5.2.2; Sec. 8.3 variant: 3)."""
    confirm_modalities: int = 2
    """Distinct modalities among them (Sec. 5.2.2)."""
    confirm_window: float = 30.0
    """Confirmation window in s (Sec. 5.2.2)."""
    confirm_radius: float = 1.5
    """Detections within this many metres refer to the same place (ours)."""


@dataclass
class DescriptorConfig:
    """Behaviour descriptor and grid (Sec. 5.2.1, App. A.1, A.2)."""

    grid: tuple[int, int, int] = (10, 10, 8)
    """N_rho, N_eta, N_kappa (Sec. 5.2, App. A.2)."""
    epsilon: float = 0.1
    """epsilon in the tortuosity denominator in m (Sec. 5.2.1)."""
    nu: float = 0.3
    """Weight of Var(omega) in the tortuosity (Sec. 5.2.1)."""
    eta_mean: str = "path"
    """How eta averages H_N(x_t): "path", over the path, each step weighted by the distance
    moved (ours: the places a policy visits; a robot that never moves has eta = 0), or
    "time", over the steps as Sec. 5.2.1 prints it (docs/deviations.md, "Uncertainty
    preference")."""
    rho_range: tuple[float, float] = (0.003, 0.52)
    """p1/p99 of raw rho from pilot episodes (App. A.1)."""
    eta_range: tuple[float, float] = (0.041, 0.89)
    """p1/p99 of raw eta (App. A.1)."""
    kappa_range: tuple[float, float] = (1.02, 8.74)
    """p1/p99 of raw kappa (App. A.1)."""
    pilot_episodes: int = 1000
    """Pilot episodes of uniform random policies for normalisation (App. A.1)."""


@dataclass
class NeatConfig:
    """NEAT genomes and variation (Sec. 5.3, App. A.4)."""

    population: int = 80
    """Offspring per iteration N_p (Sec. 5.3, App. A.4)."""
    p_weight: float = 0.8
    """Weight mutation probability p_w (App. A.4)."""
    sigma_weight: float = 0.02
    """Weight mutation noise sigma_w (App. A.4)."""
    p_add_node: float = 0.03
    """Add-node probability (App. A.4)."""
    p_add_conn: float = 0.05
    """Add-connection probability (App. A.4)."""
    p_del_conn: float = 0.01
    """Delete-connection probability (App. A.4)."""
    p_crossover: float = 0.2
    """Crossover probability (App. A.4)."""
    init_weight_std: float = 0.2
    """Std of initial weights of the minimal genomes (ours; measured on o_t of 600 steps in
    each family: at 0.5, |omega| > 0.9 on 54% of steps and 44% of random genomes only spin
    or stand; at 0.2, 6% and 9%, and one sigma_w mutation moves an output's pre-activation
    by 12% of the spread between genomes instead of 4%; docs/deviations.md)."""
    init_connection_fraction: float = 1.0
    """Share of the input -> output connections each initial genome has, drawn at random per
    genome (App. A.4: 1, fully connected; the bias -> output connections are always there)."""
    activation: str = "tanh"
    """Hidden-node activation, "tanh" or "elu" (App. A.4, Sec. 5.1); outputs are always tanh."""


@dataclass
class MapElitesConfig:
    """The MAP-Elites loop (Alg. 1, Sec. 5.3)."""

    iterations: int = 5000
    """Total iterations N (Alg. 1)."""
    episodes_per_eval: int = 12
    """Episodes E per genome (Sec. 5.3)."""
    reevaluations: int = 0
    """Archive elites evaluated again each iteration, beside the offspring and on the same
    episodes; their Q, descriptor and metrics become running means over all their episodes
    (ours, after re-evaluation MAP-Elites; 0: Alg. 1 as printed, each genome evaluated once).
    Those with the fewest episodes go first."""
    episode_t_max: float = 0.0
    """Length in s of the episodes that evaluate a genome (and of the pilot); 0: the mission
    length ``episode.t_max`` (Sec. 5.3). A skill acts for a dwell period or a few, not a whole
    mission, so a shorter episode can score it (ours; the default keeps the paper's)."""
    emitter: str = "neat"
    """How offspring are made: "neat" (Alg. 1: parents from the archive, NEAT variation) or
    "cma-me" (ours, beyond the paper: ``es_emitters`` CMA-ME improvement emitters on the
    weights of the minimal topology; ``ucmesl_cli/qd/es_emitter.py``)."""
    es_emitters: int = 2
    """CMA-ME emitters; the ``neat.population`` offspring are split evenly over them (ours)."""
    es_sigma0: float = 0.2
    """CMA-ME initial step size on the weights (ours: ``neat.init_weight_std``, the spread of
    the random initial genomes)."""
    parent_selection: str = "uniform"
    """"uniform" over filled cells (Alg. 1) or "quality" (Sec. 5.3, temperature tau)."""
    temperature: float = 1.5
    """Quality-proportional selection temperature tau (Sec. 5.3)."""
    log_every: int = 100
    """History row every this many iterations (Alg. 1 line 19)."""
    checkpoint_every: int = 100
    """Checkpoint every this many iterations (ours)."""
    randomize_sensing: bool = True
    """Randomise dropout/noise/outage rate during training (Sec. 5.3)."""
    train_dropout: tuple[float, float] = (0.0, 0.3)
    """p_d range during training (Sec. 5.3)."""
    train_noise: tuple[float, float] = (0.0, 0.15)
    """Range-noise range during training in m (Sec. 5.3)."""
    train_outage_rate: tuple[float, float] = (0.0, 0.05)
    """Outage-rate range during training in 1/s (Sec. 5.3)."""
    train_heat_intensity: tuple[float, float] = (0.0, 0.8)
    """Heat intensity range during training (Sec. 5.3)."""
    train_plume_sources: tuple[int, int] = (0, 2)
    """Toxic plume sources per training world, inclusive range (Sec. 5.3: "0-2 toxic plumes")."""
    train_water_depth: tuple[float, float] = (0.0, 0.3)
    """Water depth range of the training worlds in m (Sec. 5.3: "0-0.3 m water")."""
    train_family: str = "rubble"
    """Family used for training episodes (ours: Sec. 5.3 randomises rubble-style layouts)."""


@dataclass
class SelectorConfig:
    """Rule and learned selectors (Sec. 5.4.2-5.4.3, App. A.5)."""

    h_crit: float = 0.75
    """Rule 1 hazard threshold (Sec. 5.4.2)."""
    b_min: float = 0.15
    """Rule 2 battery threshold (Sec. 5.4.2)."""
    v_approach: float = 0.70
    """Rule 3 victim-likelihood threshold (Sec. 5.4.2)."""
    v_confirm: float = 0.40
    """Rule 4 lower victim-likelihood threshold (Sec. 5.4.2)."""
    h_search: float = 0.55
    """Rule 5 global-entropy threshold; also search mode of Sec. 5.4.4."""
    h_search_hazard: float = 0.40
    """Rule 5 hazard ceiling (Sec. 5.4.2)."""
    eta_search: float = 0.65
    """Rule 5 minimum eta (Sec. 5.4.2)."""
    approach_rho: float = 0.25
    """Rule 3 region: normalised rho below this (Sec. 5.4.2)."""
    approach_eta: float = 0.35
    """Rule 3 region: normalised eta below this (Sec. 5.4.2)."""
    confirm_rho: float = 0.30
    """Rule 4 region: normalised rho below this (Sec. 5.4.2)."""
    confirm_eta: float = 0.50
    """Rule 4 region: normalised eta below this (Sec. 5.4.2)."""
    default_descriptor: tuple[float, float, float] = (0.3, 0.5, 0.5)
    """Rule 6 b* (Sec. 5.4.2)."""
    dwell_time: float = 15.0
    """Minimum dwell time tau_dwell in s (Sec. 5.4.2, App. A.5)."""
    recovery_time: float = 0.0
    """Stuck recovery of the switching layer, off at 0: a robot whose estimated position has
    moved less than ``episode.stuck_radius`` in this many s switches at once to the next
    usable elite in order of Q, whatever the dwell time (ours, an option after a navigation
    stack's recovery behaviour; docs/deviations.md "Stuck recovery")."""
    hidden: tuple[int, ...] = (64, 64)
    """Learned selector MLP sizes (App. A.5)."""
    learning_rate: float = 3e-4
    """PPO learning rate (App. A.5)."""
    clip: float = 0.2
    """PPO clip epsilon (App. A.5)."""
    ent_coef: float = 0.01
    """Entropy bonus (App. A.5)."""
    gae_lambda: float = 0.95
    """GAE lambda (App. A.5)."""
    gamma: float = 0.995
    """Discount (App. A.5)."""
    n_steps: int = 2048
    """Rollout length (App. A.5)."""
    batch_size: int = 256
    """Mini-batch size (App. A.5)."""
    n_epochs: int = 10
    """Epochs per update (App. A.5)."""
    total_steps: int = 3_000_000
    """Training steps (Sec. 5.4.3, App. A.5)."""
    p_stay: float = 0.7
    """Sticky-action probability (Sec. 5.4.3)."""
    reward_victim: float = 10.0
    """Selector reward per confirmed victim (Sec. 5.4.3)."""
    reward_collision: float = -5.0
    """Selector reward per collision (Sec. 5.4.3)."""
    reward_hazard: float = -0.01
    """Selector hazard reward per step times c_haz (Sec. 5.4.3)."""
    decision_period: float = 4.5
    """Learned selector: seconds of control one decision (one environment step) holds its
    skill; tau_dwell (1 - p_stay), so sticky decisions hold a skill for tau_dwell on
    average (ours)."""
    min_mean_speed: float = 0.05
    """Elites whose mean speed over their evaluation episodes is below this (m/s) are never
    chosen, by a rule or by the learned selector (ours: a skill that does not move rescues
    no one; 10% of v_max). Archives without the metric keep every elite."""
    min_quality: float = 0.0
    """Elites whose Q is below this are never chosen (ours: Sec. 7.5's archive has no elite
    below Q = 0.87, so every skill the paper's selectors chose had positive quality; ours keeps
    elites of negative Q in cells nothing better reached)."""
    max_stuck_rate: float = 0.25
    """Elites whose evaluation episodes the stuck rule ended more often than this share are
    never chosen (ours; archives without ``stuck_rate`` keep every elite)."""
    mask_rho: float = 0.30
    """Action mask: while h_t >= h_crit only elites with normalised rho below this may be
    chosen (the Rule 4 bound; ours)."""
    mask_energy_quantile: float = 0.5
    """Action mask: while b_t <= b_min only elites with S_energy at or below this quantile of
    the archive's S_energy may be chosen (ours)."""
    n_envs: int = 8
    """Learned selector: parallel training episodes (the rollout of ``n_steps`` is split
    over them; ours)."""
    checkpoint_every: int = 20_480
    """Learned selector: environment steps between checkpoints into the archive (ours)."""


@dataclass
class FrontierPIDConfig:
    """Frontier exploration + PID baseline (Sec. 7.4; every value ours, the paper gives none)."""

    min_cluster: int = 6
    """Frontier clusters (8-connected) with fewer cells are dropped as map noise (ours)."""
    inflation_margin: float = 0.1
    """Clearance beyond the robot's half width below which a cell is impassable to the planner,
    in m (ours)."""
    penalty_radius: float = 0.4
    """Cells whose centre is closer than this to an obstacle (m) are passable only at a high
    cost and never goals: there the safety layer (d_min = 0.2 m from the 0.4 m wide footprint)
    stops the robot (ours)."""
    soft_radius: float = 0.9
    """Cells closer than this to an obstacle cost extra, pulling paths to mid-corridor (ours)."""
    soft_weight: float = 4.0
    """Extra cost per metre at the hard inflation edge, falling linearly to 0 at soft_radius
    (ours)."""
    replan_every: int = 10
    """Control steps between replans of one episode, counted on its own clock (1 s) (ours)."""
    goal_tolerance: float = 0.5
    """The frontier goal counts as reached within this distance, in m (ours)."""
    blacklist_radius: float = 0.8
    """Frontier cells this close to a blacklisted goal are skipped, in m (ours)."""
    stall_time: float = 8.0
    """Blacklist the goal when the robot gained less than stall_progress on it for this long, s
    (ours)."""
    stall_progress: float = 0.3
    """Progress toward the goal that resets the stall clock, in m (ours)."""
    lookahead: float = 0.8
    """Distance along the path of the point the heading controller aims at, in m (ours)."""
    kp: float = 1.6
    """Heading PID proportional gain, rad/s per rad (ours)."""
    ki: float = 0.05
    """Heading PID integral gain, rad/s per rad s (ours)."""
    kd: float = 0.15
    """Heading PID derivative gain, rad/s per rad/s (ours)."""
    integral_limit: float = 1.0
    """Anti-windup bound on the heading-error integral, rad s (ours)."""
    turn_in_place: float = 1.0
    """Heading error above which the robot turns on the spot (v = 0), rad (ours)."""
    slow_distance: float = 1.2
    """Forward clearance (from the footprint) below which the speed ramps down, m (ours)."""
    stop_distance: float = 0.3
    """Forward clearance at which the forward speed reaches zero, m (ours)."""
    front_sector: float = 0.5
    """Half-width of the forward sector for that clearance, rad (ours)."""
    look_turn: float = 6.5
    """Seconds of rotating in place to look around when no frontier remains (ours)."""
    visit_cell: float = 1.0
    """Cell size of the last-visit map used to wander when no frontier remains, m (ours)."""


@dataclass
class BaselineConfig:
    """Baselines (Sec. 7.4)."""

    frontier: FrontierPIDConfig = field(default_factory=FrontierPIDConfig)
    """Frontier exploration + PID (Sec. 7.4)."""

    ppo_hidden: tuple[int, ...] = (256, 256, 256)
    """PPO end-to-end MLP (Sec. 7.4)."""
    ppo_steps: int = 20_000_000
    """PPO training steps (Sec. 7.4)."""
    sac_hidden: tuple[int, ...] = (256, 256, 256)
    """SAC MLP (Sec. 7.4)."""
    sac_steps: int = 15_000_000
    """SAC training steps (Sec. 7.4)."""
    n_envs: int = 8
    """Sub-missions stepped side by side during training (ours)."""
    learning_rate: float = 3e-4
    """Adam learning rate of PPO and SAC (ours: the Stable-Baselines3 default; Sec. 7.4 gives none)."""
    ppo_n_steps: int = 2048
    """PPO rollout length per sub-mission (ours: the Stable-Baselines3 default)."""
    ppo_batch_size: int = 64
    """PPO mini-batch size (ours: the Stable-Baselines3 default)."""
    ppo_n_epochs: int = 10
    """PPO epochs per update (ours: the Stable-Baselines3 default)."""
    sac_buffer_size: int = 1_000_000
    """SAC replay buffer size in transitions (ours: the Stable-Baselines3 default)."""
    sac_batch_size: int = 256
    """SAC mini-batch size (ours: the Stable-Baselines3 default)."""
    sac_learning_starts: int = 100
    """SAC steps of random actions before learning (ours: the Stable-Baselines3 default)."""
    checkpoint_every: int = 100_000
    """Write the policy file every this many environment steps (ours)."""


@dataclass
class EvaluationConfig:
    """Evaluation protocol (Sec. 7, App. A.6)."""

    seeds: int = 30
    """Independent seeds per configuration (Sec. 7)."""
    evolution_runs: int = 5
    """Independent evolution runs for the Sec. 7.5 statistics (Sec. 7.5)."""
    train_seed_base: int = 0
    """First scenario seed of QD training (App. A.6: disjoint ranges; ours)."""
    selector_seed_base: int = 1_000_000_000
    """First scenario seed of selector training (App. A.6; ours)."""
    eval_seed_base: int = 2_000_000_000
    """First scenario seed of evaluation (App. A.6; ours)."""
    degradation: str = "low"
    """Degradation level of the main results (Sec. 7.6)."""
    t_max: float = 600.0
    """Mission length of evaluation episodes in s, whatever evolution used (Sec. 7.6:
    T_max = 600 s); only the smoke preset shortens it."""


@dataclass
class ComputeConfig:
    """How the work is spread over this machine (not a paper value)."""

    batch: int = 64
    """Episodes stepped in lockstep in one simulator (ours). Every episode draws its noise
    from streams of its own and moves in a physics space of its own, so it changes nothing an
    episode scores: only speed and memory."""
    chunk: int = 0
    """Evolution and pilot episodes per worker task (ours; 0: ``batch``). A chunk larger than
    ``batch`` keeps the batch full: a finished episode's slot takes the chunk's next pending
    one, instead of stepping finished robots until the longest episode ends. Like ``batch`` it
    sets which slot runs an episode, which changes nothing the episode scores."""
    workers: int = 0
    """Worker processes; 0 means every core (ours); never changes the results."""
    backend: str = "process"
    """Evaluation backend: serial, process or ray (ours)."""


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


_PRESET_OVERRIDES: dict[str, dict[str, Any]] = {
    "paper": {},
    "quick": {
        "episode": {"t_max": 60.0},
        "neat": {"population": 32},
        "map_elites": {"iterations": 200, "episodes_per_eval": 2, "log_every": 1,
                       "checkpoint_every": 20, "reevaluations": 8},
        "descriptor": {"pilot_episodes": 64},
        "selector": {"total_steps": 4096, "n_steps": 512, "batch_size": 128,
                     "n_envs": 4, "checkpoint_every": 1024},
        "baselines": {"ppo_steps": 20_000, "sac_steps": 10_000, "n_envs": 4, "ppo_n_steps": 256,
                      "sac_buffer_size": 20_000, "checkpoint_every": 2_048},
        "evaluation": {"seeds": 4, "evolution_runs": 1},
        "compute": {"batch": 32},
    },
    "lab": {
        # The paper's 600 s missions for the selector, RL training and evaluation; skills are
        # scored on 60 s episodes, as at quick (a skill acts for a dwell period, not a
        # mission; docs/deviations.md "Skill episodes"), which buys 400 iterations in
        # the time 160 of 600 s took. About two hours on 2 cores (README "Presets").
        "neat": {"population": 64},
        "map_elites": {"iterations": 400, "episodes_per_eval": 2, "log_every": 1,
                       "checkpoint_every": 10, "reevaluations": 16, "episode_t_max": 60.0},
        "descriptor": {"pilot_episodes": 64},
        "selector": {"total_steps": 65_536, "n_steps": 512, "batch_size": 256,
                     "n_envs": 4, "checkpoint_every": 8192},
        # PPO runs ~750 and SAC ~140-220 steps/s here: 300k and 100k took 6.8 and 7.6 min,
        # and the 8 environments finish 600 s missions (53 and 16; 20k SAC steps made none).
        "baselines": {"ppo_steps": 300_000, "sac_steps": 100_000, "n_envs": 8,
                      "ppo_n_steps": 256, "sac_buffer_size": 100_000, "checkpoint_every": 8_192},
        "evaluation": {"seeds": 10, "evolution_runs": 1},
        "compute": {"batch": 32, "chunk": 64},
    },
    "smoke": {
        "episode": {"t_max": 5.0},
        "neat": {"population": 4},
        "map_elites": {"iterations": 3, "episodes_per_eval": 2, "log_every": 1,
                       "checkpoint_every": 1},
        "descriptor": {"pilot_episodes": 8},
        "selector": {"total_steps": 64, "n_steps": 16, "batch_size": 8, "n_epochs": 1,
                     "decision_period": 0.2, "n_envs": 2, "checkpoint_every": 32},
        "baselines": {"ppo_steps": 256, "sac_steps": 128, "n_envs": 2, "ppo_n_steps": 32,
                      "ppo_batch_size": 32, "ppo_n_epochs": 1, "sac_buffer_size": 1_000,
                      "sac_batch_size": 32, "sac_learning_starts": 32, "checkpoint_every": 64},
        "evaluation": {"seeds": 2, "evolution_runs": 1, "t_max": 3.0},
        "compute": {"batch": 4, "workers": 1},
    },
}


def _coerce(value: Any, current: Any, where: str) -> Any:
    """Convert a TOML/JSON value to the type of the field it replaces."""
    if dataclasses.is_dataclass(current):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        return _apply(current, value, where)
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if isinstance(current, int) and not isinstance(current, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if isinstance(current, tuple):
        variable = not current or isinstance(current[0], str) or where.endswith("hidden")
        if not isinstance(value, list | tuple) or (not variable and len(value) != len(current)):
            raise ConfigError(f"{where}: expected a list of {len(current)} values, got {value!r}")
        if current:
            return tuple(_coerce(v, current[0], f"{where}[{i}]") for i, v in enumerate(value))
        return tuple(value)
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if current is None:
        if value is None or isinstance(value, int | float) and not isinstance(value, bool):
            return None if value is None else float(value)
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    return value


def _apply(obj: Any, overrides: dict[str, Any], where: str = "") -> Any:
    """A copy of dataclass ``obj`` with ``overrides`` applied recursively."""
    names = {f.name for f in dataclasses.fields(obj)}
    changes = {}
    for key, value in overrides.items():
        path = f"{where}.{key}" if where else key
        if key not in names:
            raise ConfigError(f"unknown config key {path!r}")
        current = getattr(obj, key)
        if current is None and key == "outage_rate":
            changes[key] = _coerce(value, None, path)
        else:
            changes[key] = _coerce(value, current, path)
    return dataclasses.replace(obj, **changes)


def validate(cfg: Config) -> Config:
    """Raise ConfigError on impossible values; return ``cfg``."""
    checks = [
        (cfg.episode.dt > 0, "episode.dt must be > 0"),
        (cfg.episode.t_max >= cfg.episode.dt, "episode.t_max must be >= episode.dt"),
        (cfg.evaluation.t_max >= cfg.episode.dt, "evaluation.t_max must be >= episode.dt"),
        (cfg.episode.physics_substeps >= 1, "episode.physics_substeps must be >= 1"),
        (cfg.robot.v_max > 0 and cfg.robot.omega_max > 0, "robot limits must be > 0"),
        (cfg.lidar.n_rays >= 1, "lidar.n_rays must be >= 1"),
        (0 < cfg.lidar.fov <= 2 * 3.141592653589794, "lidar.fov must be in (0, 2 pi]"),
        (cfg.neat.population >= 1, "neat.population must be >= 1"),
        (cfg.map_elites.iterations >= 0, "map_elites.iterations must be >= 0"),
        (cfg.map_elites.episodes_per_eval >= 1, "map_elites.episodes_per_eval must be >= 1"),
        (cfg.descriptor.eta_mean in ("path", "time"),
         "descriptor.eta_mean must be 'path' or 'time'"),
        (cfg.selector.min_mean_speed >= 0, "selector.min_mean_speed must be >= 0"),
        (0.0 <= cfg.selector.max_stuck_rate <= 1.0, "selector.max_stuck_rate must be in [0, 1]"),
        (cfg.map_elites.reevaluations >= 0, "map_elites.reevaluations must be >= 0"),
        (cfg.map_elites.episode_t_max >= 0, "map_elites.episode_t_max must be >= 0"),
        (cfg.map_elites.emitter in ("neat", "cma-me"),
         "map_elites.emitter must be neat or cma-me"),
        (1 <= cfg.map_elites.es_emitters <= cfg.neat.population,
         "map_elites.es_emitters must be in [1, neat.population]"),
        (cfg.map_elites.es_sigma0 > 0, "map_elites.es_sigma0 must be > 0"),
        (0.0 < cfg.neat.init_connection_fraction <= 1.0,
         "neat.init_connection_fraction must be in (0, 1]"),
        (cfg.quality.near_miss_rearm >= 0, "quality.near_miss_rearm must be >= 0"),
        (cfg.map_elites.parent_selection in ("uniform", "quality"),
         "map_elites.parent_selection must be 'uniform' or 'quality'"),
        (cfg.map_elites.train_family in FAMILIES,
         f"map_elites.train_family must be one of {', '.join(FAMILIES)}"),
        (cfg.compute.batch >= 1, "compute.batch must be >= 1"),
        (cfg.compute.chunk >= 0, "compute.chunk must be >= 0 (0: compute.batch)"),
        (cfg.compute.workers >= 0, "compute.workers must be >= 0"),
        (cfg.compute.backend in ("serial", "process", "ray"),
         "compute.backend must be serial, process or ray"),
        (all(n >= 1 for n in cfg.descriptor.grid), "descriptor.grid entries must be >= 1"),
        (cfg.degradation.reference_level in DEGRADATION_LEVELS,
         "degradation.reference_level must be a level name"),
        (cfg.maps.resolution > 0, "maps.resolution must be > 0"),
        (cfg.quality.confirm_modalities >= 1, "quality.confirm_modalities must be >= 1"),
        (cfg.selector.dwell_time >= 0, "selector.dwell_time must be >= 0"),
        (cfg.selector.recovery_time >= 0, "selector.recovery_time must be >= 0"),
        (0.0 <= cfg.selector.p_stay < 1.0, "selector.p_stay must be in [0, 1)"),
        (cfg.selector.decision_period >= cfg.episode.dt,
         "selector.decision_period must be >= episode.dt"),
        (0.0 <= cfg.selector.mask_energy_quantile <= 1.0,
         "selector.mask_energy_quantile must be in [0, 1]"),
        (min(cfg.selector.n_envs, cfg.selector.n_steps, cfg.selector.batch_size,
             cfg.selector.n_epochs, cfg.selector.checkpoint_every) >= 1,
         "selector.n_envs, n_steps, batch_size, n_epochs and checkpoint_every must be >= 1"),
        (len(cfg.selector.hidden) >= 1 and all(h >= 1 for h in cfg.selector.hidden),
         "selector.hidden must be one or more positive layer sizes"),
        (len(cfg.selector.default_descriptor) == 3
         and all(0.0 <= x <= 1.0 for x in cfg.selector.default_descriptor),
         "selector.default_descriptor must be three values in [0, 1]"),
    ]
    bl = cfg.baselines
    for name in ("ppo_steps", "sac_steps", "n_envs", "ppo_n_steps", "ppo_batch_size",
                 "ppo_n_epochs", "sac_buffer_size", "sac_batch_size", "checkpoint_every"):
        checks.append((getattr(bl, name) >= 1, f"baselines.{name} must be >= 1"))
    checks += [
        (bl.learning_rate > 0, "baselines.learning_rate must be > 0"),
        (bl.sac_learning_starts >= 0, "baselines.sac_learning_starts must be >= 0"),
        (bool(bl.ppo_hidden) and bool(bl.sac_hidden)
         and all(h >= 1 for h in (*bl.ppo_hidden, *bl.sac_hidden)),
         "baselines.ppo_hidden and sac_hidden must be non-empty, every entry >= 1"),
    ]
    n, me, d = cfg.neat, cfg.map_elites, cfg.descriptor
    for name in ("p_weight", "p_add_node", "p_add_conn", "p_del_conn", "p_crossover"):
        checks.append((0.0 <= getattr(n, name) <= 1.0, f"neat.{name} must be in [0, 1]"))
    checks += [
        (n.activation in ("tanh", "elu"), "neat.activation must be 'tanh' or 'elu'"),
        (n.sigma_weight >= 0 and n.init_weight_std >= 0, "neat weight stds must be >= 0"),
        (me.temperature > 0, "map_elites.temperature must be > 0"),
        (me.log_every >= 1, "map_elites.log_every must be >= 1"),
        (me.checkpoint_every >= 1, "map_elites.checkpoint_every must be >= 1"),
        (d.pilot_episodes >= 1, "descriptor.pilot_episodes must be >= 1"),
        (d.epsilon > 0, "descriptor.epsilon must be > 0"),
    ]
    for name in ("rho_range", "eta_range", "kappa_range"):
        lo, hi = getattr(d, name)
        checks.append((hi > lo, f"descriptor.{name} must have p99 > p1"))
    for name in ("train_dropout", "train_noise", "train_outage_rate", "train_heat_intensity",
                 "train_plume_sources", "train_water_depth"):
        lo, hi = getattr(me, name)
        checks.append((0 <= lo <= hi, f"map_elites.{name} must be 0 <= lo <= hi"))
    for fam in FAMILIES:
        f = cfg.scenarios.family(fam)
        checks.append((f.odometry_drift in ("moderate", "high"),
                       f"scenarios.{fam}.odometry_drift must be 'moderate' or 'high'"))
        for name in ("n_rooms", "n_victims", "n_hazards", "n_dynamic"):
            lo, hi = getattr(f, name)
            checks.append((0 <= lo <= hi, f"scenarios.{fam}.{name} must be 0 <= lo <= hi"))
        checks.append((f.n_victims[0] >= 1, f"scenarios.{fam}.n_victims must start at >= 1"))
    for ok, message in checks:
        if not ok:
            raise ConfigError(message)
    return cfg


def load_config(preset: str = "paper", path: str | Path | None = None,
                overrides: dict[str, Any] | None = None) -> Config:
    """The resolved config: ``preset`` defaults, then the TOML file, then ``overrides``.

    Args:
        preset: one of ``smoke``, ``quick``, ``lab``, ``paper``.
        path: an optional TOML file whose tables mirror the dataclasses
            (``[episode]\\nt_max = 120``).
        overrides: an optional nested dict applied last.

    Raises:
        ConfigError: unknown preset, unreadable or invalid file, unknown key or bad value.
    """
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    cfg = _apply(Config(preset=preset), _PRESET_OVERRIDES[preset])
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {p}") from None
        except IsADirectoryError:
            raise ConfigError(f"config path is a directory: {p}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read config file {p}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {p} is not valid TOML: {exc}") from None
        data.pop("preset", None)
        cfg = _apply(cfg, data)
    if overrides:
        cfg = _apply(cfg, overrides)
    return validate(cfg)


def _migrate(data: dict[str, Any]) -> dict[str, Any]:
    """A stored config of an earlier version in today's keys (same meaning).

    * ``hazards.heat_radius`` (one heat-pocket radius range for every family) became
      ``scenarios.<family>.heat_radius``: each family gets the stored range.
    """
    hazards = data.get("hazards")
    if isinstance(hazards, dict) and "heat_radius" in hazards:
        radius = hazards.pop("heat_radius")
        scenarios = data.setdefault("scenarios", {})
        for family in FAMILIES:
            scenarios.setdefault(family, {}).setdefault("heat_radius", radius)
    return data


def config_from_json(text: str) -> Config:
    """Rebuild a Config from the JSON stored in an output file (files of earlier versions
    are read in today's keys, ``_migrate``)."""
    data = _migrate(json.loads(text))
    preset = data.pop("preset", "paper")
    return validate(_apply(Config(preset=preset), data))
