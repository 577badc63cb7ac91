"""The rule selector of Sec. 5.4.2 on crafted archives with known descriptors."""

from __future__ import annotations

import numpy as np
import pytest

from tests.selectors.skill_helpers import GRID, crafted_archive, crafted_elites, elite
from ucmesl_cli.config import SelectorConfig
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.selectors.rule import (
    RuleSelector,
    Selector,
    SkillLibrary,
    box_distance,
    fired_rule,
)
from ucmesl_cli.storage.elites import Elite

SEL = SelectorConfig()
ELITES = crafted_elites()


def g_state(*, hazard=0.1, victim=0.1, battery=0.9, h_global=0.3):
    g = np.zeros(8)
    g[4], g[5], g[6], g[1] = hazard, victim, battery, h_global
    return g


def selector(elites=ELITES):
    return RuleSelector(SEL, SkillLibrary.from_elites(elites, GRID))


def test_rule_selector_satisfies_the_protocol():
    assert isinstance(selector(), Selector)


@pytest.mark.parametrize(("g", "rule"), [
    (g_state(hazard=0.75), 1),
    (g_state(battery=0.15), 2),
    (g_state(victim=0.70), 3),
    (g_state(victim=0.40), 4),
    (g_state(victim=0.69), 4),
    (g_state(h_global=0.55, hazard=0.39), 5),
    (g_state(h_global=0.55, hazard=0.40), 6),
    (g_state(h_global=0.54), 6),
    (g_state(victim=0.39), 6),
])
def test_each_rule_fires_on_its_condition(g, rule):
    assert fired_rule(g[None], SEL).tolist() == [rule]


def test_rules_are_taken_in_priority_order():
    g = np.stack([
        g_state(hazard=0.8, battery=0.1, victim=0.9, h_global=0.9),  # 1 over 2, 3
        g_state(hazard=0.3, battery=0.1, victim=0.9, h_global=0.9),  # 2 over 3, 5
        g_state(hazard=0.3, victim=0.9, h_global=0.9),               # 3 over 5
        g_state(hazard=0.3, victim=0.5, h_global=0.9),               # 4 over 5
        g_state(hazard=0.8, victim=0.5),                             # 1 over 4
    ])
    assert fired_rule(g, SEL).tolist() == [1, 2, 3, 4, 1]


def test_each_rule_picks_its_elite():
    sel = selector()
    assert sel.choice == {1: 0, 2: 6, 4: 3, 5: 5, 6: 4}
    g = np.stack([g_state(hazard=0.9), g_state(battery=0.1), g_state(victim=0.5),
                  g_state(h_global=0.9), g_state(), g_state(victim=0.8, hazard=0.9)])
    chosen, rule = sel.select_with_rule(g, np.full(6, 4))
    assert rule.tolist() == [1, 2, 4, 5, 6, 1]
    assert chosen.tolist() == [0, 6, 3, 5, 4, 0]
    np.testing.assert_array_equal(sel.select(g, np.full(6, 4)), chosen)


def test_rule_3_takes_the_region_elite_nearest_the_running_skill():
    sel = selector()
    g = np.stack([g_state(victim=0.9)] * 4)
    # From elite 4 (0.35, 0.55, 0.55): elite 1 at distance sqrt(0.2075) beats elite 2 at
    # sqrt(0.225); from elite 5 (0.6, 0.9, 0.9): elite 2 (sqrt(0.7625)) beats 1 (sqrt(1.01));
    # a running skill inside the region is kept.
    assert sel.select(g, np.array([4, 5, 2, 1])).tolist() == [1, 2, 2, 1]
    assert sel.approach.tolist() == [1, 1, 2, 1, 1, 2, 1]


def test_rule_6_prefers_the_cell_of_b_star_over_a_nearer_descriptor():
    """b* = (0.3, 0.5, 0.5) lies in cell (3, 5, 4); its elite wins even if a neighbour's
    descriptor is nearer b*."""
    elites = [elite(0, 0.29, 0.50, 0.50, q=1.0), elite(1, 0.39, 0.59, 0.61, q=0.0)]
    assert elites[1].cell == (3, 5, 4)
    assert selector(elites).choice[6] == 1


def test_rule_6_falls_back_to_the_nearest_descriptor():
    elites = [e for e in ELITES if e.index != 4]
    # Nearest to b*: elite 3 (0.28, 0.45, 0.50) at distance sqrt(0.0029), now row 3.
    assert selector(elites).choice[6] == 3


def test_empty_regions_fall_back_to_the_filled_cells_nearest_the_region():
    elites = [
        elite(0, 0.30, 0.30, 0.5, q=1.0),  # 0.05 from Rule 3's box; on Rule 4's border
        elite(1, 0.20, 0.50, 0.5, q=2.0),  # 0.15 from Rule 3's box; on Rule 4's border
        elite(2, 0.80, 0.60, 0.5, q=0.0),  # 0.05 below Rule 5's eta >= 0.65
        elite(3, 0.50, 0.60, 0.2, q=3.0),  # 0.05 below Rule 5's eta >= 0.65, better Q
    ]
    sel = selector(elites)
    assert sel.approach.tolist() == [0, 0, 0, 0]
    # Rule 4's strict region is empty; elites 0 and 1 lie on its border (distance 0): the
    # better Q wins.
    assert sel.choice[4] == 1
    assert sel.choice[5] == 3


def test_ties_go_to_the_higher_quality():
    elites = [elite(0, 0.1, 0.5, 0.5, q=1.0, s_energy=0.2),
              elite(1, 0.1, 0.6, 0.5, q=2.0, s_energy=0.2)]
    sel = selector(elites)
    assert sel.choice[1] == 1 and sel.choice[2] == 1


def test_box_distance():
    d = np.array([[0.1, 0.1, 0.5], [0.5, 0.1, 0.5], [0.5, 0.5, 0.5]])
    np.testing.assert_allclose(box_distance(d, (0, 0, 0), (0.25, 0.35, 1)),
                               [0.0, 0.25, np.hypot(0.25, 0.15)])


def test_library_from_a_real_archive_and_through_plain_params():
    archive = crafted_archive([f"g{i}" for i in range(len(ELITES))])
    lib = SkillLibrary.from_elites(archive.elites(), archive.grid)
    again = SkillLibrary.from_params(lib.to_params())
    np.testing.assert_array_equal(again.descriptors, lib.descriptors)
    np.testing.assert_array_equal(again.metrics["S_energy"], lib.metrics["S_energy"])
    assert RuleSelector(SEL, again).choice == RuleSelector(SEL, lib).choice
    # archive rows are in cell order: the Rule 1 elite (min rho) is still genome g0
    assert lib.genomes[RuleSelector(SEL, lib).choice[1]] == "g0"


def test_bad_libraries_are_refused():
    with pytest.raises(UcmeslError, match="empty"):
        SkillLibrary.from_elites([], GRID)
    no_energy = [Elite(cell=(0, 0, 0), index=0, descriptor=np.zeros(3), quality=0.0,
                       metrics={}, genome=None)]
    with pytest.raises(UcmeslError, match="S_energy"):
        selector(no_energy)
    with pytest.raises(UcmeslError, match="grid"):
        SkillLibrary.from_elites(ELITES, (2, 2, 2))


def _with_metrics(elites, **metrics):
    """Copies of ``elites`` with per-elite metric values (name -> list, one per elite)."""
    out = []
    for i, e in enumerate(elites):
        m = dict(e.metrics)
        m.update({k: float(v[i]) for k, v in metrics.items()})
        out.append(Elite(cell=e.cell, index=e.index, descriptor=e.descriptor,
                         quality=e.quality, metrics=m, genome=e.genome))
    return out


def test_no_rule_chooses_an_elite_that_does_not_move_or_gets_stuck():
    # The elites each rule chose on the crafted archive (1: 0, 2: 6, 4: 3, 5: 5, 6: 4, and
    # Rule 3's region 1 and 2) now stand still or end stuck; every rule must look elsewhere.
    speed = [0.0, 0.2, 0.2, 0.01, 0.0, 0.2, 0.2]
    stuck = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.5]
    sel = RuleSelector(SEL, SkillLibrary.from_elites(
        _with_metrics(ELITES, mean_speed=speed, stuck_rate=stuck), GRID))
    usable = {1, 2}
    assert set(np.flatnonzero(sel.usable)) == usable
    assert set(sel.choice.values()) <= usable
    assert set(sel.approach.tolist()) <= usable
    before = RuleSelector(SEL, SkillLibrary.from_elites(ELITES, GRID))
    assert before.choice[5] == 5 and before.choice[1] == 0  # what the filter changed


def test_a_library_where_nothing_moves_keeps_its_fastest_elite():
    speed = [0.01, 0.0, 0.02, 0.0, 0.0, 0.03, 0.0]
    sel = RuleSelector(SEL, SkillLibrary.from_elites(_with_metrics(ELITES, mean_speed=speed),
                                                     GRID))
    assert np.flatnonzero(sel.usable).tolist() == [5]
    assert set(sel.choice.values()) == {5}


def test_the_learned_selector_mask_never_admits_an_immobile_elite():
    from ucmesl_cli.selectors.learned import SafetyMask

    speed = [0.2, 0.2, 0.0, 0.2, 0.2, 0.2, 0.0]
    lib = SkillLibrary.from_elites(_with_metrics(ELITES, mean_speed=speed), GRID)
    mask = SafetyMask(SEL, lib)
    g = np.stack([g_state(), g_state(hazard=0.8), g_state(battery=0.1),
                  g_state(hazard=0.8, battery=0.1)])
    m = mask(g)
    assert m.shape == (4, len(ELITES))
    assert not m[:, [2, 6]].any()
    assert m.any(axis=1).all()
