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

:func:`load_archive` and :class:`Archive` are the storage layer's
(:mod:`ucmesl_cli.storage.archive_file`), :class:`Skill` and :class:`SkillSet` the skills
layer's (:mod:`ucmesl_cli.skills.skill`): one reader type, re-exported here.
"""

from __future__ import annotations

import os

import ucmesl_cli.baselines  # noqa: F401  (registers frontier-pid, ppo, sac)
import ucmesl_cli.selectors  # noqa: F401  (registers rule, learned)
from ucmesl_cli.config import Config, load_config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.skills.skill import Skill, SkillSet
from ucmesl_cli.skills.skill_types import SKILL_TYPES
from ucmesl_cli.storage.archive_file import Archive, ArchiveInfo, load_archive
from ucmesl_cli.storage.archive_file import check_archive as _check_archive
from ucmesl_cli.storage.elites import Elite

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
