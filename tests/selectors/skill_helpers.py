"""A crafted skill archive with known descriptors, shared by the selector and switching tests."""

from __future__ import annotations

import numpy as np

from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.qd.archive import SkillArchive
from ucmesl_cli.skills.genome import Genome
from ucmesl_cli.skills.innovation import InnovationTracker
from ucmesl_cli.skills.variation import minimal_genome
from ucmesl_cli.storage.elites import Elite

GRID = (10, 10, 8)


def elite(i, rho, eta, kappa, q, s_energy=0.3, genome=None) -> Elite:
    """An elite at descriptor (rho, eta, kappa) in its cell of GRID."""
    d = np.array([rho, eta, kappa])
    cell = tuple(int(c) for c in np.minimum(np.floor(d * GRID), np.array(GRID) - 1))
    return Elite(cell=cell, index=i, descriptor=d, quality=q,
                 metrics={"S_energy": s_energy, "mean_speed": 0.2}, genome=genome)


# (rho, eta, kappa, Q, S_energy) of seven elites in distinct cells; which rule each is for.
ROWS = [
    (0.05, 0.80, 0.30, 1.0, 0.30),  # 0: min rho (Rule 1); eta >= 0.65
    (0.20, 0.30, 0.20, 2.0, 0.25),  # 1: Rule 3 region (and Rule 4's)
    (0.10, 0.20, 0.75, 0.5, 0.40),  # 2: Rule 3 region (and Rule 4's)
    (0.28, 0.45, 0.50, 3.0, 0.20),  # 3: Rule 4 region only, best Q there
    (0.35, 0.55, 0.55, 4.0, 0.10),  # 4: in b*'s cell (3, 5, 4): Rule 6
    (0.60, 0.90, 0.90, 5.0, 0.50),  # 5: eta >= 0.65, best Q there: Rule 5
    (0.90, 0.10, 0.10, 0.0, 0.05),  # 6: min S_energy: Rule 2
]


def skill_genomes(n: int, seed: int = 0) -> list[Genome]:
    """``n`` minimal skill genomes with different random weights."""
    rng = np.random.default_rng(seed)
    tracker = InnovationTracker(OBS_DIM, 2)
    return [minimal_genome(OBS_DIM, 2, tracker, rng, 0.5) for _ in range(n)]


def crafted_elites(genomes: list | None = None) -> list[Elite]:
    """The seven elites of ROWS (with ``genomes`` as their solutions, if given)."""
    genomes = genomes if genomes is not None else [None] * len(ROWS)
    return [elite(i, r, e, k, q, s, genomes[i]) for i, (r, e, k, q, s) in enumerate(ROWS)]


def crafted_archive(genomes: list) -> SkillArchive:
    """A SkillArchive holding the ROWS elites with ``genomes``."""
    archive = SkillArchive(grid=GRID, metric_names=("S_energy", "mean_speed"))
    rows = np.array(ROWS)
    archive.add(genomes, rows[:, :3], rows[:, 3],
                {"S_energy": rows[:, 4], "mean_speed": np.full(len(ROWS), 0.2)})
    return archive
