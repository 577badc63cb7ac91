"""The baselines of Sec. 7.4: Frontier exploration + PID, end-to-end PPO and SAC."""

from __future__ import annotations

from dataclasses import dataclass, field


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
