"""A mission's per-step reward (Eq. 1-6) and the safety override layer (Sec. 5.5, App. A.3)."""

from __future__ import annotations

from dataclasses import dataclass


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
