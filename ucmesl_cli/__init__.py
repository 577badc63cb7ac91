"""UC-MESL: uncertainty-conditioned MAP-Elites skill library for rescue robots.

The Python API (``docs/api.md``) is importable from here::

    from ucmesl_cli import load_archive
    skill = load_archive("skills.h5").skill((3, 4, 2))
    actions = skill.act(obs)  # (N, 132) -> (N, 2)

The names are loaded on first use, so ``import ucmesl_cli`` (and ``ucmesl --version``) does
not pay for numpy, h5py, pyribs or numba.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from ucmesl_cli._version import __version__

__all__ = [
    "OBS_DIM",
    "SKILL_TYPES",
    "Archive",
    "ArchiveInfo",
    "Config",
    "Controller",
    "ControllerSpec",
    "Elite",
    "EpisodeResults",
    "FunctionController",
    "Mission",
    "SafetyLayer",
    "ScenarioSet",
    "Skill",
    "SkillSet",
    "UcmeslError",
    "__version__",
    "check_archive",
    "generate_world",
    "load_archive",
    "load_config",
    "run_controller",
    "run_mission",
]

_MISSION_EXPORTS: dict[str, str] = {
    "Controller": "ucmesl_cli.mission.controllers",
    # through the API module, which registers every built-in controller kind
    "ControllerSpec": "ucmesl_cli.api",
    "FunctionController": "ucmesl_cli.mission.controllers",
    "EpisodeResults": "ucmesl_cli.mission.mission",
    "Mission": "ucmesl_cli.mission.mission",
    "run_mission": "ucmesl_cli.mission.mission",
    "SafetyLayer": "ucmesl_cli.mission.safety",
    "ScenarioSet": "ucmesl_cli.mission.runner",
    "run_controller": "ucmesl_cli.mission.runner",
    "generate_world": "ucmesl_cli.sim.generate",
}

# Public name -> module that defines it (every name of ``__all__`` but ``__version__``).
_EXPORTS: dict[str, str] = {name: _MISSION_EXPORTS.get(name, "ucmesl_cli.api")
                            for name in __all__ if name != "__version__"}

if TYPE_CHECKING:
    from ucmesl_cli.api import (
        OBS_DIM,
        SKILL_TYPES,
        Archive,
        ArchiveInfo,
        Config,
        ControllerSpec,
        Elite,
        Skill,
        SkillSet,
        UcmeslError,
        check_archive,
        load_archive,
        load_config,
    )
    from ucmesl_cli.mission.controllers import Controller, FunctionController
    from ucmesl_cli.mission.mission import EpisodeResults, Mission, run_mission
    from ucmesl_cli.mission.runner import ScenarioSet, run_controller
    from ucmesl_cli.mission.safety import SafetyLayer
    from ucmesl_cli.sim.generate import generate_world


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'ucmesl_cli' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
