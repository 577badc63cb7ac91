"""The onboard estimate: occupancy, semantic, victim and hazard maps and the SLAM backend
(Sec. 4.1-4.5).
"""

from __future__ import annotations

from dataclasses import dataclass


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
