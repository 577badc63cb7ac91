"""The four presets: each resolves, round-trips through its stored JSON and changes only the
budget."""

from __future__ import annotations

import pytest

from ucmesl_cli.config import PRESETS, ConfigError, config_from_json, load_config
from ucmesl_cli.qd.evaluator import skill_episode_config


@pytest.mark.parametrize("preset", PRESETS)
def test_presets_resolve_and_roundtrip(preset):
    cfg = load_config(preset)
    assert cfg.preset == preset
    assert config_from_json(cfg.to_json()) == cfg


def test_presets_change_only_their_budget():
    """quick and smoke shrink the budget; the method's numbers stay the paper's (literals)."""
    for preset in ("quick", "smoke"):
        cfg = load_config(preset)
        assert cfg.neat.p_weight == 0.8 and cfg.neat.sigma_weight == 0.02
        assert cfg.map_elites.temperature == 1.5 and tuple(cfg.descriptor.grid) == (10, 10, 8)
        assert tuple(cfg.quality.weights) == (5.0, 1.0, 2.0, 0.5, 3.0)
        assert cfg.episode.dt == 0.1
    smoke = load_config("smoke")
    assert smoke.episode.t_max == 5.0 and smoke.steps_per_episode == 50
    assert smoke.neat.population == 4 and smoke.map_elites.episodes_per_eval == 2


def test_smoke_is_smaller_than_quick_is_smaller_than_paper():
    s, q, p = (load_config(n) for n in ("smoke", "quick", "paper"))
    assert s.episode.t_max < q.episode.t_max < p.episode.t_max
    assert s.neat.population <= q.neat.population <= p.neat.population
    assert s.map_elites.iterations < q.map_elites.iterations < p.map_elites.iterations


def test_lab_keeps_the_papers_missions_with_a_budget_between_quick_and_paper():
    q, lab, p = (load_config(n) for n in ("quick", "lab", "paper"))
    # Missions (selector, RL, evaluation) keep the paper's length; skills are scored on
    # shorter episodes, as at quick.
    assert lab.episode.t_max == p.episode.t_max == 600.0
    assert lab.steps_per_episode == p.steps_per_episode
    assert lab.evaluation.t_max == p.evaluation.t_max
    assert 0 < lab.map_elites.episode_t_max < lab.episode.t_max
    assert skill_episode_config(lab).episode.t_max == lab.map_elites.episode_t_max

    def robot_steps(c):
        per_episode = skill_episode_config(c).steps_per_episode
        return (c.map_elites.iterations * c.neat.population * c.map_elites.episodes_per_eval
                * per_episode)
    assert robot_steps(q) < robot_steps(lab) < robot_steps(p)
    # Its chunks keep the batch full: a finished episode's slot takes a pending one.
    assert lab.compute.chunk > lab.compute.batch


def test_unknown_preset():
    with pytest.raises(ConfigError, match="unknown preset"):
        load_config("huge")
