"""A saved archive of the crafted elites, for the learned-selector tests."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from tests.selectors.skill_helpers import ROWS, crafted_archive, skill_genomes
from ucmesl_cli.config import Config, load_config
from ucmesl_cli.mission.metrics import descriptor_ranges
from ucmesl_cli.storage.archive_file import empty_history, normalization_dict, save_archive

SMOKE = load_config("smoke")


def short_config(t_max: float = 1.0, **selector) -> Config:
    """The smoke config with ``t_max``-second episodes and ``selector`` overrides."""
    cfg = dataclasses.replace(SMOKE, episode=dataclasses.replace(SMOKE.episode, t_max=t_max))
    return dataclasses.replace(cfg, selector=dataclasses.replace(cfg.selector, **selector))


def save_crafted(path: Path, cfg: Config = SMOKE, genomes: list | None = None) -> Path:
    """Save the seven crafted elites (``skill_helpers.ROWS``) as an archive file."""
    genomes = skill_genomes(len(ROWS)) if genomes is None else genomes
    save_archive(path, crafted_archive(genomes), cfg.to_json(),
                 normalization_dict(descriptor_ranges(cfg.descriptor)), empty_history(),
                 {"iteration": 0, "rng_state": np.random.default_rng(0).bit_generator.state})
    return path
