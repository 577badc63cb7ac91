"""The simulated world's sections: degradation levels."""

from __future__ import annotations

import pytest

from ucmesl_cli.config import DEGRADATION_LEVELS, Config


def test_degradation_levels_are_monotone():
    cfg = Config()
    rows = [cfg.degradation.level(n) for n in DEGRADATION_LEVELS]
    for a, b in zip(rows, rows[1:], strict=False):
        assert a.lidar_dropout < b.lidar_dropout
        assert a.range_noise < b.range_noise
        assert a.victim_fp_rate < b.victim_fp_rate
    assert cfg.degradation.fp_scale(cfg.degradation.reference_level) == pytest.approx(1.0)
