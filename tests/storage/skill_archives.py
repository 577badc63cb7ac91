"""A small but realistic skill archive written by the library (a test fixture builder).

The genomes have ``OBS_DIM`` inputs and are grown by the real NEAT operators: hidden nodes of
both activations, disabled (split) genes, added and deleted connections, and non-zero node
biases, so a reader that ignores any of those computes different actions. The stored config
uses speed limits different from the defaults, so a reader must take them from the file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ucmesl_cli.config import Config, load_config
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.qd.map_elites import METRIC_NAMES
from ucmesl_cli.skills.genome import ACT_ELU, ACT_TANH, NODE_HIDDEN, NODE_OUTPUT, Genome
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import (
    minimal_genome,
    mutate_add_connection,
    mutate_add_node,
    mutate_delete_connection,
    split_connection,
)
from ucmesl_cli.storage.archive_file import empty_history, save_archive

V_MAX, OMEGA_MAX = 0.8, 1.7
"""Speed limits of the stored config (not the defaults 0.5 and 1.0)."""
NORM = {"rho": [0.003, 0.52], "eta": [0.041, 0.89], "kappa": [1.02, 8.74]}


def skill_config() -> Config:
    """The smoke preset with the fixture's speed limits."""
    cfg = load_config("smoke")
    return dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, v_max=V_MAX,
                                                              omega_max=OMEGA_MAX))


def grown_genome(tracker: InnovationTracker, rng: np.random.Generator) -> Genome:
    """A minimal genome after several structural mutations, with random node biases."""
    g = minimal_genome(OBS_DIM, 2, tracker, rng, 0.3)
    for step in range(int(rng.integers(3, 7))):
        act = ACT_ELU if step % 2 else ACT_TANH
        g = mutate_add_node(g, tracker, rng, activation=act)
        g = mutate_add_connection(g, tracker, rng, weight_std=1.0)
        # Split a gene leaving a hidden node: hidden -> hidden chains (several levels).
        hidden = g.nodes["id"][g.nodes["kind"] == NODE_HIDDEN]
        deep = np.flatnonzero(g.conns["enabled"] & np.isin(g.conns["src"], hidden))
        if len(deep):
            innovation = int(g.conns["innovation"][deep[rng.integers(len(deep))]])
            g = split_connection(g, innovation, tracker, activation=ACT_ELU - act)
    g = mutate_delete_connection(g, rng)
    g = g.copy()
    grown = (g.nodes["kind"] == NODE_HIDDEN) | (g.nodes["kind"] == NODE_OUTPUT)
    g.nodes["bias"][grown] = rng.normal(0.0, 0.5, int(grown.sum()))
    # Big weights on the hidden nodes' inputs so ELU sees negative and positive sums.
    into_hidden = np.isin(g.conns["dst"], g.nodes["id"][g.nodes["kind"] == NODE_HIDDEN])
    g.conns["weight"][into_hidden] *= 3.0
    return g


def write_skill_archive(path: Path, *, k: int = 9, seed: int = 0) -> dict:
    """Write a ``k``-elite archive to ``path``; returns what was put in.

    Returns:
        Dict with ``genomes`` (k), ``descriptors`` (k, 3), ``quality`` (k,), ``metrics``
        (name -> (k,)), ``config`` and ``path``, in insertion order (one cell each).
    """
    cfg = skill_config()
    rng = np.random.default_rng(seed)
    tracker = InnovationTracker(OBS_DIM, 2)
    genomes = [grown_genome(tracker, rng) for _ in range(k)]
    grid = np.asarray(cfg.descriptor.grid)
    flat = rng.choice(int(np.prod(grid)), size=k, replace=False)
    cells = np.stack(np.unravel_index(flat, grid), axis=1)
    desc = (cells + rng.uniform(0.05, 0.95, size=(k, 3))) / grid
    quality = rng.normal(1.0, 2.0, size=k)
    metrics = {m: rng.uniform(0.0, 1.0, size=k) for m in METRIC_NAMES}
    metrics["ttfv"][0] = np.nan
    archive = SkillArchive.from_config(cfg, METRIC_NAMES)
    archive.add(genomes, desc, quality, metrics)
    loop = {"iteration": 5, "rng_state": rng.bit_generator.state,
            "innovation": tracker.state(), "population": genomes[:2], "mode": "map-elites"}
    save_archive(path, archive, cfg.to_json(), NORM, empty_history(), loop)
    return {"genomes": genomes, "descriptors": desc, "quality": quality, "metrics": metrics,
            "cells": cells, "config": cfg, "path": path}
