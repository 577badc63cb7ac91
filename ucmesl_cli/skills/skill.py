"""Skills: one elite's compiled NEAT network (:class:`Skill`) or several at once
(:class:`SkillSet`), the networks a loaded archive hands out
(:meth:`ucmesl_cli.storage.archive_file.Archive.skill`, ``.skills``).

The network is compiled on construction (``skills.network`` is imported then, not with this
module), so reading an archive does not pay for it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ucmesl_cli.errors import UcmeslError

if TYPE_CHECKING:
    from ucmesl_cli.skills.genome import Genome
    from ucmesl_cli.skills.network import NetworkBatch
    from ucmesl_cli.storage.elites import Elite

__all__ = ["Skill", "SkillSet"]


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
