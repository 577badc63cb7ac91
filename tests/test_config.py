"""Config dataclasses, presets and TOML overrides."""

from __future__ import annotations

import json

import pytest

from ucmesl_cli.config import (
    DEGRADATION_LEVELS,
    PRESETS,
    Config,
    ConfigError,
    config_from_json,
    load_config,
)
from ucmesl_cli.qd.evaluation import skill_episode_config


def test_every_field_has_a_docstring():
    """Each field of every config dataclass is followed by a one-line docstring."""
    import ast
    import inspect

    import ucmesl_cli.config as module

    tree = ast.parse(inspect.getsource(module))
    undocumented = []
    for cls in (n for n in tree.body if isinstance(n, ast.ClassDef)):
        body = cls.body
        for i, node in enumerate(body):
            if isinstance(node, ast.AnnAssign) and cls.name != "Config":
                nxt = body[i + 1] if i + 1 < len(body) else None
                if not (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                        and isinstance(nxt.value.value, str)):
                    undocumented.append(f"{cls.name}.{node.target.id}")
    assert undocumented == []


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


def test_degradation_levels_are_monotone():
    cfg = Config()
    rows = [cfg.degradation.level(n) for n in DEGRADATION_LEVELS]
    for a, b in zip(rows, rows[1:], strict=False):
        assert a.lidar_dropout < b.lidar_dropout
        assert a.range_noise < b.range_noise
        assert a.victim_fp_rate < b.victim_fp_rate
    assert cfg.degradation.fp_scale(cfg.degradation.reference_level) == pytest.approx(1.0)


def test_toml_override(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[episode]\nt_max = 120\n[scenarios.rubble]\nn_victims = [2, 3]\n")
    cfg = load_config("quick", f)
    assert cfg.episode.t_max == 120.0
    assert cfg.scenarios.rubble.n_victims == (2, 3)
    assert cfg.neat.population == load_config("quick").neat.population


@pytest.mark.parametrize("text, fragment", [
    ("[episode]\nbogus = 1\n", "unknown config key 'episode.bogus'"),
    ("[episode]\nt_max = 'long'\n", "expected a number"),
    ("[compute]\nbatch = 0\n", "compute.batch"),
    ("[scenarios.rubble]\nn_victims = [1, 2, 3]\n", "expected a list of 2"),
    ("not toml = = =", "not valid TOML"),
])
def test_bad_config_files_raise(tmp_path, text, fragment):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=fragment.replace("[", r"\[").replace(".", r"\.")):
        load_config("smoke", f)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config("smoke", tmp_path / "nope.toml")


def test_unknown_preset():
    with pytest.raises(ConfigError, match="unknown preset"):
        load_config("huge")


def test_a_stored_config_of_an_earlier_version_reads_in_todays_keys():
    """Files written before the heat radius became per family keep their meaning."""
    data = json.loads(load_config("quick").to_json())
    for fam in ("rubble", "flood", "urban"):
        del data["scenarios"][fam]["heat_radius"]
    data["hazards"]["heat_radius"] = [3.0, 5.0]
    cfg = config_from_json(json.dumps(data))
    for fam in ("rubble", "flood", "urban"):
        assert cfg.scenarios.family(fam).heat_radius == (3.0, 5.0)
    with pytest.raises(ConfigError, match="heat_radius"):
        load_config("quick", overrides={"hazards": {"heat_radius": [3.0, 5.0]}})
