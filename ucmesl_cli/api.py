"""The ucmesl Python API: load a skill archive, list its elites, run its skills.

Everything here is re-exported from the package (``from ucmesl_cli import load_archive``)::

    archive = load_archive("skills.h5")              # validated, read-only
    archive.cells, archive.descriptors, archive.quality   # (K, 3), (K, 3), (K,)
    skill = archive.skill(archive.best().cell)
    actions = skill.act(obs)                          # (N, 132) -> (N, 2): (v, omega)

Arrays are batch-first: the leading axis runs over elites (``K``) or observations (``N``).
The command line uses the same functions (``ucmesl inspect-archive`` reads through
:func:`load_archive`). Errors caused by bad input are :class:`UcmeslError` with a one-line
message; damaged or foreign files are its subclass ``ArchiveError``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import ucmesl_cli.baselines  # noqa: F401  (registers frontier-pid, ppo, sac)
import ucmesl_cli.selectors  # noqa: F401  (registers rule, learned)
from ucmesl_cli.config import Config, config_from_json, load_config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.skills.skill_types import SKILL_TYPES, skill_type
from ucmesl_cli.storage.archive_file import ArchiveInfo, read_archive
from ucmesl_cli.storage.archive_file import check_archive as _check_archive
from ucmesl_cli.storage.elites import Elite

if TYPE_CHECKING:
    from ucmesl_cli.skills.genome import Genome
    from ucmesl_cli.skills.network import NetworkBatch

__all__ = [
    "OBS_DIM",
    "SKILL_TYPES",
    "Archive",
    "ArchiveInfo",
    "Config",
    "ControllerSpec",
    "Elite",
    "Skill",
    "SkillSet",
    "UcmeslError",
    "check_archive",
    "load_archive",
    "load_config",
]

def check_archive(path: str | os.PathLike) -> ArchiveInfo:
    """Validate every part of an archive file and summarise it.

    Args:
        path: a ``ucmesl-archive`` file (``skills.h5``).

    Returns:
        An :class:`ArchiveInfo`: grid, filled cells, coverage, QD-score, max/mean/min Q,
        genome sizes, history rows.

    Raises:
        ArchiveError: (a :class:`UcmeslError`) naming the first problem, in one line.
    """
    return _check_archive(path)


def load_archive(path: str | os.PathLike) -> Archive:
    """Read and validate a skill archive (the checks of :func:`check_archive`).

    Args:
        path: a ``ucmesl-archive`` file (``skills.h5``).

    Raises:
        ArchiveError: (a :class:`UcmeslError`) if the file is missing, damaged, foreign or
            written by a newer ucmesl.
    """
    p = Path(path)
    data, info = read_archive(p)
    return Archive(path=p, data=data, info=info)


def _actions(net: NetworkBatch, obs: Any, rows: np.ndarray | None) -> np.ndarray:
    """Run ``net`` on ``obs`` (N, n_in) or (n_in,), row r on genome ``rows[r]``."""
    x = np.asarray(obs, dtype=np.float64)
    single = x.ndim == 1
    if single:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != net.n_in:
        raise UcmeslError(f"observations must have shape (N, {net.n_in}), got {np.shape(obs)}")
    if not np.all(np.isfinite(x)):
        raise UcmeslError("observations must be finite")
    if rows is None:
        rows = np.zeros(len(x), dtype=np.int64)
    out = net.forward(x, rows)
    return out[0] if single else out


class Skill:
    """One elite's NEAT network, compiled for batched evaluation (Sec. 5.1).

    Build it with :meth:`Archive.skill` (or :meth:`from_genome`); call :meth:`act`.

    Attributes:
        elite: the archive entry (cell, descriptor, Q, metrics, genome); None for a bare
            genome.
        v_max: linear speed limit in m/s the outputs are scaled to.
        omega_max: angular speed limit in rad/s.
    """

    def __init__(self, genome: Genome, *, v_max: float, omega_max: float,
                 elite: Elite | None = None) -> None:
        from ucmesl_cli.skills.network import NetworkBatch

        try:
            self._net = NetworkBatch.from_genomes([genome], v_max=v_max, omega_max=omega_max)
        except ValueError as exc:
            raise UcmeslError(f"cannot compile the genome: {exc}") from None
        self.genome = genome
        self.elite = elite
        self.v_max = float(v_max)
        self.omega_max = float(omega_max)

    @classmethod
    def from_genome(cls, genome: Genome, *, v_max: float, omega_max: float) -> Skill:
        """A skill from a bare genome (e.g. one made by ``skills.variation``)."""
        return cls(genome, v_max=v_max, omega_max=omega_max)

    @property
    def n_in(self) -> int:
        """Observation size (``OBS_DIM`` = 132 for archives made by ``ucmesl evolve``)."""
        return self._net.n_in

    @property
    def cell(self) -> tuple[int, int, int] | None:
        """The archive cell (i_rho, i_eta, i_kappa), or None for a bare genome."""
        return None if self.elite is None else self.elite.cell

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions for a batch of observations.

        Args:
            obs: (N, n_in) observations o_t (layout in ``docs/observation.md``); a single
                (n_in,) observation is also accepted.

        Returns:
            (N, 2) float64 actions ``(v, omega)`` with v in [0, v_max] and omega in
            [-omega_max, omega_max]; (2,) for a single observation.

        Raises:
            UcmeslError: if the shape is wrong or a value is not finite.
        """
        return _actions(self._net, obs, None)

    __call__ = act

    def __repr__(self) -> str:
        where = f"cell={self.cell}, Q={self.elite.quality:.4g}" if self.elite else "bare genome"
        return (f"Skill({where}, hidden={self.genome.n_hidden}, "
                f"connections={self.genome.n_enabled})")


class SkillSet:
    """Several skills compiled together: each observation row runs its own skill.

    Build it with :meth:`Archive.skills`. One call evaluates a batch in which rows use
    different networks, which is how a selector switching skills per robot runs them.

    Attributes:
        elites: the S archive entries, in the order ``act``'s ``skill`` indexes them.
    """

    def __init__(self, elites: Sequence[Elite], *, v_max: float, omega_max: float) -> None:
        from ucmesl_cli.skills.network import NetworkBatch

        if len(elites) == 0:
            raise UcmeslError("a SkillSet needs at least one elite")
        self.elites = list(elites)
        self._net = NetworkBatch.from_genomes([e.genome for e in self.elites], v_max=v_max,
                                              omega_max=omega_max)

    def __len__(self) -> int:
        return len(self.elites)

    @property
    def cells(self) -> np.ndarray:
        """(S, 3) int cells of the skills, row s for skill index s."""
        return np.array([e.cell for e in self.elites], dtype=np.int64).reshape(-1, 3)

    def act(self, obs: np.ndarray, skill: np.ndarray) -> np.ndarray:
        """Actions of N rows, row r computed by skill ``skill[r]``.

        Args:
            obs: (N, n_in) observations.
            skill: (N,) integer skill indices in [0, S).

        Returns:
            (N, 2) float64 actions (v, omega).

        Raises:
            UcmeslError: on a wrong shape, a non-finite value or an index outside [0, S).
        """
        rows = np.asarray(skill)
        if rows.ndim != 1 or not np.issubdtype(rows.dtype, np.integer):
            raise UcmeslError(f"skill must be an (N,) integer array, got {rows.dtype} "
                              f"{rows.shape}")
        if len(rows) and (rows.min() < 0 or rows.max() >= len(self)):
            raise UcmeslError(f"skill indices must lie in [0, {len(self)})")
        if np.ndim(obs) != 2 or np.shape(obs)[0] != len(rows):
            raise UcmeslError(f"obs must be ({len(rows)}, {self._net.n_in}) for {len(rows)} "
                              f"skill indices, got {np.shape(obs)}")
        return _actions(self._net, obs, rows.astype(np.int64))


class Archive:
    """A loaded, validated skill archive (read-only). Build it with :func:`load_archive`.

    Every per-elite array is in cell order (flat index ``i_rho * N_eta * N_kappa + i_eta *
    N_kappa + i_kappa``), the order of :meth:`elites`.

    Attributes:
        path: the file it was read from.
        config: the configuration the archive was made with.
        normalization: ``{"rho": [p1, p99], "eta": [...], "kappa": [...], ...}`` used to
            normalise the descriptors (App. A.1).
        info: the :func:`check_archive` summary.
        history: column name -> (H,) array, one row per logged iteration.
        loop_state: the resumable MAP-Elites state (iteration, generator, population, ...).
        header: the file's root attributes (format, versions, creation time, platform).
    """

    def __init__(self, *, path: Path, data: Any, info: ArchiveInfo) -> None:
        self.path = path
        self.info = info
        self.config = config_from_json(data.config_json)
        self.normalization = data.normalization
        self.history = data.history
        self.loop_state = data.loop_state
        self.header = data.header
        self._archive = data.archive
        self._elites = list(self._archive.elites())
        self._arrays = self._archive.as_arrays()

    def __len__(self) -> int:
        return len(self._elites)

    def __repr__(self) -> str:
        return (f"Archive({str(self.path)!r}, {len(self)}/{self.info.cells} cells, "
                f"QD-score {self.info.qd_score:.4g})")

    @property
    def grid(self) -> tuple[int, int, int]:
        """Bins per axis (N_rho, N_eta, N_kappa); (10, 10, 8) in the paper."""
        return self.info.grid

    @property
    def mode(self) -> str:
        """``"map-elites"``, or ``"single"`` for the single-policy NEAT baseline."""
        return str(self.loop_state.get("mode", "map-elites"))

    @property
    def metric_names(self) -> tuple[str, ...]:
        """Names of the per-elite metrics (per-episode means)."""
        return tuple(self._archive.metric_names)

    @property
    def cells(self) -> np.ndarray:
        """(K, 3) int cells (i_rho, i_eta, i_kappa) of the filled cells."""
        return np.asarray(self._arrays["index"], dtype=np.int64).reshape(-1, 3)

    @property
    def descriptors(self) -> np.ndarray:
        """(K, 3) normalised descriptors (rho, eta, kappa) in [0, 1]."""
        return self._arrays["descriptor"].copy()

    @property
    def quality(self) -> np.ndarray:
        """(K,) quality Q of each elite (Sec. 5.2.2)."""
        return self._arrays["quality"].copy()

    @property
    def metrics(self) -> dict[str, np.ndarray]:
        """Metric name -> (K,) per-episode means (NaN where undefined, e.g. ``ttfv``)."""
        return {k: v.copy() for k, v in self._arrays["metrics"].items()}

    def elites(self) -> list[Elite]:
        """Every elite (cell, index, descriptor, quality, metrics, genome), in cell order."""
        return list(self._elites)

    def elite(self, cell: Sequence[int]) -> Elite:
        """The elite of ``cell`` (i_rho, i_eta, i_kappa).

        Raises:
            UcmeslError: if the cell is outside the grid or empty.
        """
        c = tuple(int(x) for x in cell)
        if len(c) != 3 or any(not 0 <= x < n for x, n in zip(c, self.grid, strict=True)):
            raise UcmeslError(f"cell {c} is outside the {'x'.join(map(str, self.grid))} grid")
        found = self._archive.elite_at(c)
        if found is None:
            raise UcmeslError(f"cell {c} of {self.path} is empty")
        return found

    def best(self) -> Elite:
        """The elite with the highest Q (the first in cell order on ties)."""
        if not self._elites:
            raise UcmeslError(f"{self.path} holds no elites")
        return self._elites[int(np.argmax(self.quality))]

    def skill_types(self) -> list[str]:
        """(K,) Sec. 7.5 skill-type label of each elite (rule in ``docs/deviations.md``)."""
        v_max = self.config.robot.v_max
        return [skill_type(e.descriptor, e.metrics.get("mean_speed", 0.0) / v_max)
                for e in self._elites]

    def skill(self, cell: Sequence[int]) -> Skill:
        """The skill of ``cell``, scaled by the stored config's ``robot.v_max``/``omega_max``.

        Raises:
            UcmeslError: if the cell is outside the grid or empty.
        """
        e = self.elite(cell)
        return Skill(e.genome, v_max=self.config.robot.v_max,
                     omega_max=self.config.robot.omega_max, elite=e)

    def skills(self, cells: Sequence[Sequence[int]] | np.ndarray | None = None) -> SkillSet:
        """Several skills compiled together; every elite (in cell order) by default.

        Args:
            cells: (S, 3) cells to include, in the order :meth:`SkillSet.act` indexes them.
        """
        elites = (self.elites() if cells is None
                  else [self.elite(c) for c in np.asarray(cells, dtype=np.int64).reshape(-1, 3)])
        return SkillSet(elites, v_max=self.config.robot.v_max,
                        omega_max=self.config.robot.omega_max)
