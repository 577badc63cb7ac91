"""Reading configs: TOML overrides, bad files, and stored JSON of earlier versions."""

from __future__ import annotations

import json

import pytest

from ucmesl_cli.config import ConfigError, config_from_json, load_config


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
