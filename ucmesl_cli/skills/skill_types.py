"""The skill-type distribution of Sec. 7.5, by a fixed rule on the descriptor.

The paper labels archive cells qualitatively. ucmesl labels each elite from its normalised
descriptor b = (rho, eta, kappa) and its mean speed as a fraction of v_max, first match wins;
the rule and its reasons are in ``docs/deviations.md`` ("Skill types (Sec. 7.5)"):

1. ``risk_tolerant_transit``: rho >= 0.6 and mean speed >= 0.5 v_max (fast through hazard);
2. ``frontier_seeking``: eta >= 0.6 (spends its time where the map is uncertain);
3. ``wall_following``: kappa >= 0.6 (tortuous, tight-turning paths);
4. ``cautious_approach``: rho < 0.3, eta < 0.4 and mean speed < 0.5 v_max;
5. ``corridor_sweeping``: kappa < 0.3 (straight, systematic paths);
6. ``hybrid``: everything else.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

import numpy as np

SKILL_TYPES = ("corridor_sweeping", "frontier_seeking", "wall_following", "cautious_approach",
               "risk_tolerant_transit", "hybrid")
HIGH = 0.6
LOW_RHO = 0.3
LOW_ETA = 0.4
LOW_KAPPA = 0.3
FAST = 0.5  # fraction of v_max


def skill_type(descriptor: np.ndarray, speed_fraction: float) -> str:
    """The label of one elite from its (3,) normalised descriptor and mean v / v_max."""
    rho, eta, kappa = (float(x) for x in descriptor)
    fast = speed_fraction >= FAST
    if rho >= HIGH and fast:
        return "risk_tolerant_transit"
    if eta >= HIGH:
        return "frontier_seeking"
    if kappa >= HIGH:
        return "wall_following"
    if rho < LOW_RHO and eta < LOW_ETA and not fast:
        return "cautious_approach"
    if kappa < LOW_KAPPA:
        return "corridor_sweeping"
    return "hybrid"


def distribution(labels: Iterable[str]) -> dict[str, float]:
    """Fraction of elites per skill type (every type present, 0 when absent)."""
    counts = Counter(labels)
    total = sum(counts.values())
    return {k: (counts[k] / total if total else 0.0) for k in SKILL_TYPES}
