"""The evaluation protocol: seeds, seed ranges, degradation level, mission length (Sec. 7,
App. A.6).
"""

from __future__ import annotations

from dataclasses import dataclass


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
