"""``ucmesl config show``: print the resolved configuration."""

from __future__ import annotations

import dataclasses

import typer
from rich.console import Console
from rich.table import Table

from ucmesl_cli.cli.common import ConfigOpt, JsonOpt, PresetOpt, echo_json, resolve_config

app = typer.Typer(help="Inspect the configuration.", no_args_is_help=True,
                  context_settings={"help_option_names": ["-h", "--help"]})


def _rows(obj: object, prefix: str = ""):
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from _rows(value, name + ".")
        else:
            yield name, value


@app.command("show")
def show(preset: PresetOpt = None, config: ConfigOpt = None, json_out: JsonOpt = False) -> None:
    """Print the resolved config (preset, then --config overrides)."""
    cfg = resolve_config(preset, config)
    if json_out:
        echo_json(cfg.to_dict())
        return
    table = Table(title=f"ucmesl config (preset {cfg.preset})", show_lines=False)
    table.add_column("field")
    table.add_column("value")
    for name, value in _rows(cfg):
        table.add_row(name, repr(value))
    Console().print(table)
