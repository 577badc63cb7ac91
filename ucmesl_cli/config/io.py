"""Reading configs: presets, TOML files and nested dicts applied with type coercion
(``load_config``), and the JSON stored in output files read back (``config_from_json``,
files of earlier versions in today's keys). Writing is ``Config.to_json``.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path
from typing import Any

from ucmesl_cli.config.errors import ConfigError
from ucmesl_cli.config.presets import PRESET_OVERRIDES, PRESETS
from ucmesl_cli.config.root import Config
from ucmesl_cli.config.sim import FAMILIES
from ucmesl_cli.config.validate import validate


def _coerce(value: Any, current: Any, where: str) -> Any:
    """Convert a TOML/JSON value to the type of the field it replaces."""
    if dataclasses.is_dataclass(current):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        return _apply(current, value, where)
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if isinstance(current, int) and not isinstance(current, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if isinstance(current, tuple):
        variable = not current or isinstance(current[0], str) or where.endswith("hidden")
        if not isinstance(value, list | tuple) or (not variable and len(value) != len(current)):
            raise ConfigError(f"{where}: expected a list of {len(current)} values, got {value!r}")
        if current:
            return tuple(_coerce(v, current[0], f"{where}[{i}]") for i, v in enumerate(value))
        return tuple(value)
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if current is None:
        if value is None or isinstance(value, int | float) and not isinstance(value, bool):
            return None if value is None else float(value)
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    return value


def _apply(obj: Any, overrides: dict[str, Any], where: str = "") -> Any:
    """A copy of dataclass ``obj`` with ``overrides`` applied recursively."""
    names = {f.name for f in dataclasses.fields(obj)}
    changes = {}
    for key, value in overrides.items():
        path = f"{where}.{key}" if where else key
        if key not in names:
            raise ConfigError(f"unknown config key {path!r}")
        current = getattr(obj, key)
        if current is None and key == "outage_rate":
            changes[key] = _coerce(value, None, path)
        else:
            changes[key] = _coerce(value, current, path)
    return dataclasses.replace(obj, **changes)


def load_config(preset: str = "paper", path: str | Path | None = None,
                overrides: dict[str, Any] | None = None) -> Config:
    """The resolved config: ``preset`` defaults, then the TOML file, then ``overrides``.

    Args:
        preset: one of ``smoke``, ``quick``, ``lab``, ``paper``.
        path: an optional TOML file whose tables mirror the dataclasses
            (``[episode]\\nt_max = 120``).
        overrides: an optional nested dict applied last.

    Raises:
        ConfigError: unknown preset, unreadable or invalid file, unknown key or bad value.
    """
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    cfg = _apply(Config(preset=preset), PRESET_OVERRIDES[preset])
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"config file not found: {p}") from None
        except IsADirectoryError:
            raise ConfigError(f"config path is a directory: {p}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read config file {p}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {p} is not valid TOML: {exc}") from None
        data.pop("preset", None)
        cfg = _apply(cfg, data)
    if overrides:
        cfg = _apply(cfg, overrides)
    return validate(cfg)


def _migrate(data: dict[str, Any]) -> dict[str, Any]:
    """A stored config of an earlier version in today's keys (same meaning).

    * ``hazards.heat_radius`` (one heat-pocket radius range for every family) became
      ``scenarios.<family>.heat_radius``: each family gets the stored range.
    """
    hazards = data.get("hazards")
    if isinstance(hazards, dict) and "heat_radius" in hazards:
        radius = hazards.pop("heat_radius")
        scenarios = data.setdefault("scenarios", {})
        for family in FAMILIES:
            scenarios.setdefault(family, {}).setdefault("heat_radius", radius)
    return data


def config_from_json(text: str) -> Config:
    """Rebuild a Config from the JSON stored in an output file (files of earlier versions
    are read in today's keys, ``_migrate``)."""
    data = _migrate(json.loads(text))
    preset = data.pop("preset", "paper")
    return validate(_apply(Config(preset=preset), data))
