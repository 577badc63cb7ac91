"""The Sec. 7.5 skill-type rule of docs/deviations.md, one crafted elite per type."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.skills.skill_types import SKILL_TYPES, distribution, skill_type


@pytest.mark.parametrize("rho, eta, kappa, speed, expected", [
    # one elite per type
    (0.8, 0.2, 0.5, 0.7, "risk_tolerant_transit"),
    (0.4, 0.8, 0.5, 0.2, "frontier_seeking"),
    (0.4, 0.5, 0.9, 0.2, "wall_following"),
    (0.1, 0.2, 0.5, 0.2, "cautious_approach"),
    (0.4, 0.5, 0.1, 0.7, "corridor_sweeping"),
    (0.4, 0.5, 0.5, 0.7, "hybrid"),
])
def test_each_type_on_a_crafted_descriptor(rho, eta, kappa, speed, expected):
    assert skill_type(np.array([rho, eta, kappa]), speed) == expected


@pytest.mark.parametrize("rho, eta, kappa, speed, expected", [
    # first match wins: risky and fast beats frontier, frontier beats wall-following ...
    (0.9, 0.9, 0.9, 0.9, "risk_tolerant_transit"),
    (0.9, 0.9, 0.9, 0.1, "frontier_seeking"),  # risky but slow is not "transit"
    (0.2, 0.3, 0.9, 0.1, "wall_following"),  # wall-following beats cautious
    (0.2, 0.3, 0.1, 0.1, "cautious_approach"),  # cautious beats corridor sweeping
    (0.2, 0.3, 0.1, 0.6, "corridor_sweeping"),  # fast, so not cautious
    # thresholds: >= 0.6 is high, < 0.3 / < 0.4 is low, speed 0.5 v_max is fast
    (0.6, 0.0, 0.5, 0.5, "risk_tolerant_transit"),
    (0.59, 0.6, 0.5, 0.5, "frontier_seeking"),
    (0.3, 0.2, 0.5, 0.2, "hybrid"),  # rho = 0.3 is not low
    (0.29, 0.4, 0.5, 0.2, "hybrid"),  # eta = 0.4 is not low
    (0.29, 0.39, 0.3, 0.49, "cautious_approach"),
    (0.5, 0.5, 0.3, 0.2, "hybrid"),  # kappa = 0.3 is not straight
])
def test_priority_and_thresholds(rho, eta, kappa, speed, expected):
    assert skill_type(np.array([rho, eta, kappa]), speed) == expected


def test_distribution_counts_every_type():
    labels = ["hybrid", "frontier_seeking", "frontier_seeking", "wall_following"]
    d = distribution(labels)
    assert list(d) == list(SKILL_TYPES)
    assert d == {"corridor_sweeping": 0.0, "frontier_seeking": 0.5, "wall_following": 0.25,
                 "cautious_approach": 0.0, "risk_tolerant_transit": 0.0, "hybrid": 0.25}
    assert distribution([]) == dict.fromkeys(SKILL_TYPES, 0.0)
