"""Quality-diversity: the quality objective Q, the behaviour descriptor with its grid and
normalisation, and the MAP-Elites loop (Sec. 5.2-5.3, Alg. 1, App. A.1-A.2).
"""

from __future__ import annotations

from dataclasses import dataclass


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
