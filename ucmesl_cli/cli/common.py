"""Options and helpers shared by the subcommands."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from ucmesl_cli.config import (
    DEGRADATION_LEVELS,
    FAMILIES,
    PRESETS,
    Config,
    ConfigError,
    load_config,
)
from ucmesl_cli.errors import UcmeslError

PresetOpt = Annotated[str | None, typer.Option(
    "--preset", help=f"Configuration preset: {', '.join(PRESETS)}.")]
ConfigOpt = Annotated[Path | None, typer.Option(
    "--config", help="TOML file overriding any config field.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object for scripts.")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Run seed.")]


def resolve_config(preset: str | None, config: Path | None, default: str = "paper",
                   overrides: dict[str, Any] | None = None) -> Config:
    """The config for a command: preset (or ``default``), then ``--config``, then overrides."""
    return load_config(preset or default, config, overrides)


def check_choice(value: str, choices: tuple[str, ...], what: str) -> str:
    """``value`` if it is one of ``choices``, else a one-line error naming them."""
    if value not in choices:
        raise ConfigError(f"unknown {what} {value!r}; choose one of {', '.join(choices)}")
    return value


def check_family(value: str) -> str:
    """Validate an environment family name."""
    return check_choice(value, FAMILIES, "family")


def check_level(value: str) -> str:
    """Validate a degradation level name."""
    return check_choice(value, DEGRADATION_LEVELS, "degradation level")


def check_positive(value: int, name: str) -> int:
    """``value`` if >= 1, else a one-line error."""
    if value < 1:
        raise UcmeslError(f"{name} must be >= 1, got {value}")
    return value


def check_output(path: Path, overwrite: bool = False) -> Path:
    """Refuse to overwrite an existing file (unless asked) or write into a missing folder."""
    if path.exists() and path.is_dir():
        raise UcmeslError(f"output path is a directory: {path}")
    if path.exists() and not overwrite:
        raise UcmeslError(f"output file exists: {path} (pass --force to overwrite)")
    if not path.parent.exists():
        raise UcmeslError(f"output folder does not exist: {path.parent}")
    return path


def echo_json(obj: Any) -> None:
    """Print one JSON object on stdout."""
    typer.echo(json.dumps(obj, indent=2, sort_keys=True, default=float))
