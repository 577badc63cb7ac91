"""Controllers: what turns (o_t, g_t) into raw actions, and how to name one for a worker.

A :class:`Controller` has ``reset(mission)`` (called once after ``Mission.reset``) and
``act(obs, g, mission) -> (B, 2)`` raw (v, omega); the mission's safety layer has the last
word. A controller that also has ``reset_slots(mission, rows)`` (called after
``Mission.reset_slots``) can drive a mission whose slots take new episodes as others end;
one that acts differently per episode (a genome per episode) also has
``assign(rows, episodes)``: slots ``rows`` now run the chunk's episodes ``episodes``. A user's
own controller is any object with ``reset`` and ``act``, or a plain function
``fn(obs, g) -> (B, 2)`` wrapped in :class:`FunctionController`. A controller's own random
draws come from the episodes' seeds (``mission.episode_seeds``), one stream per episode.

Work is shipped to worker processes as a :class:`ControllerSpec` (a kind name, plain
parameters and genomes; picklable, no code), rebuilt there by :func:`build_controller` from
the registry ``CONTROLLERS`` (kind -> factory or "module:factory", imported on first use).
The mission layer registers its own kinds (``random``, ``skills`` and the reference
controllers); a package above it registers the kinds it provides with
:func:`register_controller` when it is imported (``ucmesl_cli.selectors``: ``rule``,
``learned``; ``ucmesl_cli.baselines``: ``frontier-pid``, ``ppo``, ``sac``), so this module
never names a module above it. A spec cut into chunks (``mission/runner.py::make_chunks``)
carries its kind's "module:factory" in :attr:`ControllerSpec.factory`, so a worker process
that never imported the providing package rebuilds it all the same.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from ucmesl_cli import seeds
from ucmesl_cli.config import Config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.skills.genome import Genome

if TYPE_CHECKING:
    from ucmesl_cli.mission.mission import Mission
    from ucmesl_cli.streams import RowStreams


@runtime_checkable
class Controller(Protocol):
    """Anything that drives a :class:`~ucmesl_cli.mission.mission.Mission`."""

    def reset(self, mission: Mission) -> None:
        """Called once when the mission starts."""

    def act(self, obs: np.ndarray, g: np.ndarray, mission: Mission) -> np.ndarray:
        """(B, 2) raw (v, omega) for o_t (B, OBS_DIM) and g_t (B, 8)."""


class FunctionController:
    """A stateless controller from ``fn(obs, g) -> (B, 2)``.

    ``fn`` may also take the mission as a third argument (``pass_mission=True``).
    """

    def __init__(self, fn: Callable[..., np.ndarray], *, pass_mission: bool = False) -> None:
        self.fn = fn
        self.pass_mission = pass_mission

    def reset(self, mission: Mission) -> None:
        return None

    def reset_slots(self, mission: Mission, rows: np.ndarray) -> None:
        return None

    def act(self, obs: np.ndarray, g: np.ndarray, mission: Mission) -> np.ndarray:
        if self.pass_mission:
            return np.asarray(self.fn(obs, g, mission), dtype=np.float64)
        return np.asarray(self.fn(obs, g), dtype=np.float64)


class RandomController:
    """Uniform random (v, omega) every step: the pilot policy of App. A.1. Each episode
    draws from its own stream (keyed by its seed), so its actions do not depend on its slot."""

    def __init__(self, cfg: Config) -> None:
        self.v_max = cfg.robot.v_max
        self.omega_max = cfg.robot.omega_max
        self.rng: RowStreams | None = None

    def reset(self, mission: Mission) -> None:
        from ucmesl_cli.streams import RowStreams

        self.rng = RowStreams(mission.episode_seeds, seeds.RANDOM_POLICY)

    def reset_slots(self, mission: Mission, rows: np.ndarray) -> None:
        assert self.rng is not None, "reset() comes first"
        self.rng.seed_rows(rows, mission.episode_seeds[np.asarray(rows, dtype=np.int64)])

    def act(self, obs: np.ndarray, g: np.ndarray, mission: Mission) -> np.ndarray:
        assert self.rng is not None, "reset() comes first"
        u = self.rng.random(2)
        return np.column_stack([self.v_max * u[:, 0],
                                self.omega_max * (2.0 * u[:, 1] - 1.0)])


class GenomeController:
    """NEAT skills, one per episode: episode ``e`` runs ``genomes[rows[e]]``, every slot in
    one compiled pass. A batch of B slots starts on episodes 0 .. B - 1; :meth:`assign` moves
    a slot to another episode."""

    def __init__(self, cfg: Config, genomes: list[Genome], rows: np.ndarray) -> None:
        from ucmesl_cli.skills.network import NetworkBatch

        if not genomes:
            raise UcmeslError("a skill controller needs at least one genome")
        self.net = NetworkBatch.from_genomes(genomes, v_max=cfg.robot.v_max,
                                             omega_max=cfg.robot.omega_max)
        self.episode_rows = np.asarray(rows, dtype=np.int64)
        self.rows = self.episode_rows.copy()
        """Genome of each slot."""

    def reset(self, mission: Mission) -> None:
        if self.episode_rows.ndim != 1 or self.episode_rows.size < mission.n:
            raise UcmeslError(f"skill rows {self.episode_rows.shape} do not match a batch of "
                              f"{mission.n} episodes")
        self.rows = self.episode_rows[:mission.n].copy()

    def reset_slots(self, mission: Mission, rows: np.ndarray) -> None:
        return None

    def assign(self, rows: np.ndarray, episodes: np.ndarray) -> None:
        """Slots ``rows`` now run episodes ``episodes`` (their genomes)."""
        self.rows[np.asarray(rows, dtype=np.int64)] = self.episode_rows[
            np.asarray(episodes, dtype=np.int64)]

    def act(self, obs: np.ndarray, g: np.ndarray, mission: Mission) -> np.ndarray:
        return self.net.forward(obs, self.rows)


@dataclass
class ControllerSpec:
    """A picklable description of a controller for one batch of episodes."""

    kind: str
    """Registry name (``CONTROLLERS``)."""
    params: dict[str, Any] = field(default_factory=dict)
    """Plain (JSON-like) parameters of the kind."""
    genomes: list[Genome] = field(default_factory=list)
    """Skill genomes the controller runs (skills, selectors)."""
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Row -> genome index, for kinds that run one genome per episode."""
    factory: str = ""
    """``"module:factory"`` that builds the kind ("": look the kind up in ``CONTROLLERS``);
    set by :func:`with_factory` so that another process can rebuild the spec."""

    def subset(self, lo: int, hi: int) -> ControllerSpec:
        """The spec for rows ``lo:hi`` of a larger batch (genomes renumbered)."""
        if not len(self.rows):
            return self
        rows = np.asarray(self.rows[lo:hi], dtype=np.int64)
        used, local = np.unique(rows, return_inverse=True)
        return ControllerSpec(kind=self.kind, params=dict(self.params),
                              genomes=[self.genomes[i] for i in used],
                              rows=local.astype(np.int64), factory=self.factory)


def _random(spec: ControllerSpec, cfg: Config, n: int) -> Controller:
    return RandomController(cfg)


def _genomes(spec: ControllerSpec, cfg: Config, n: int) -> Controller:
    rows = spec.rows if len(spec.rows) else np.zeros(n, dtype=np.int64)
    return GenomeController(cfg, spec.genomes, rows)


def _reference(name: str) -> Callable[[ControllerSpec, Config, int], Controller]:
    """The factory of reference controller ``name`` (``mission/reference.py``)."""
    def factory(spec: ControllerSpec, cfg: Config, n: int) -> Controller:
        from ucmesl_cli.mission.reference import REFERENCE_POLICIES

        policy = REFERENCE_POLICIES[name](**spec.params)
        return FunctionController(lambda obs, g, mission: policy(obs, g, mission.frame),
                                  pass_mission=True)
    factory.__name__ = f"{name}_controller"
    factory.__doc__ = f"Registry factory of kind {name!r} (``spec.params``: its keyword args)."
    return factory


Factory = Callable[[ControllerSpec, Config, int], Controller]
"""``(spec, cfg, n) -> Controller`` for a batch of ``n`` slots."""

CONTROLLERS: dict[str, str | Factory] = {
    "random": _random,
    "skills": _genomes,
    "still": _reference("still"),
    "spin": _reference("spin"),
    "driver": _reference("driver"),
    "explorer": _reference("explorer"),
}
"""kind -> factory (or ``"module:name"`` of one): this layer's kinds, and those the packages
above registered (:func:`register_controller`)."""


def register_controller(kind: str, factory: str | Factory) -> None:
    """Make ``kind`` buildable: ``factory`` is the callable or its ``"module:name"`` (imported
    on first use, so registering costs nothing). A package registers the kinds it provides
    when it is imported."""
    if isinstance(factory, str) and factory.count(":") != 1:
        raise ValueError(f"a factory name is 'module:name', got {factory!r}")
    CONTROLLERS[kind] = factory


def with_factory(spec: ControllerSpec) -> ControllerSpec:
    """``spec`` with its kind's ``"module:name"`` factory filled in (when its kind was
    registered by name), for shipping to a process that may not have registered it."""
    factory = CONTROLLERS.get(spec.kind)
    if spec.factory or not isinstance(factory, str):
        return spec
    return dataclasses.replace(spec, factory=factory)


def build_controller(spec: ControllerSpec, cfg: Config, n: int) -> Controller:
    """The controller ``spec`` names, for a batch of ``n`` slots."""
    factory = CONTROLLERS.get(spec.kind) or spec.factory
    if not factory:
        raise UcmeslError(f"unknown controller {spec.kind!r}; choose one of "
                          f"{', '.join(sorted(CONTROLLERS))}")
    if isinstance(factory, str):
        module, name = factory.split(":")
        factory = getattr(importlib.import_module(module), name)
    return factory(spec, cfg, n)
