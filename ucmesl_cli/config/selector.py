"""The rule and learned selectors and the switching layer (Sec. 5.4.2-5.4.3, App. A.5)."""

from __future__ import annotations

from dataclasses import dataclass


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
