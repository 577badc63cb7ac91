"""The methods of the result tables and the model files they are built from (Sec. 7.4).

``METHODS`` is the registry ``ucmesl evaluate`` runs, in table order: method name -> which
model file it needs (a key of ``MODEL_FILES``, or None) and how to build the
:class:`~ucmesl_cli.mission.controllers.ControllerSpec` of one (family, level) group of
episodes from the loaded models. A new method is one :class:`Method` entry (and, if it needs
one, a :class:`ModelFile` entry with its loader).
"""

from __future__ import annotations

import hashlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import ucmesl_cli.baselines  # noqa: F401  (registers frontier-pid, ppo, sac)
import ucmesl_cli.selectors  # noqa: F401  (registers rule, learned)
from ucmesl_cli import seeds
from ucmesl_cli.config import Config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.mission.controllers import CONTROLLERS, ControllerSpec
from ucmesl_cli.storage.archive_file import Archive, load_archive


@dataclass(frozen=True)
class ModelFile:
    """A kind of model file a method can need."""

    option: str
    """The command-line option that names it."""
    what: str
    """What it holds, for messages."""
    load: Callable[[Path], Any]
    """Read and validate the file; a one-line UcmeslError if it is unusable, ModelUnavailable
    if it is fine but lacks what the method needs."""
    path_of: str | None = None
    """The model key whose path this model is read from (None: its own)."""


class ModelUnavailable(UcmeslError):
    """A valid model file that lacks what a method needs (e.g. no trained selector)."""


@dataclass(frozen=True)
class GroupContext:
    """What a method's spec builder knows about one (family, level) group of episodes."""

    cfg: Config
    family: str
    level: str
    n: int
    """Episodes in the group."""
    stream: tuple[int, ...]
    """(family index, level index, seed offset): the group's seed-stream indices."""
    models: dict[str, Any]
    """Loaded models by ``MODEL_FILES`` key."""


@dataclass(frozen=True)
class Method:
    """One row of the result tables."""

    label: str
    """Name in the tables (the paper's wording)."""
    kind: str
    """The controller kind (``CONTROLLERS``) its specs use (checked importable up front)."""
    build: Callable[[GroupContext], ControllerSpec]
    """The controller of a group's episodes."""
    model: str | None = None
    """The ``MODEL_FILES`` key it needs (None: no model file)."""
    single_policy: bool = False
    """A single-policy baseline (Sec. 7.4): a candidate reference of the comparison tests.
    UC-MESL variants and its fixed-skill ablations are not."""


def _archive_model(path: Path) -> Archive:
    data = load_archive(path)
    mode = data.loop_state.get("mode", "map-elites")
    if mode != "map-elites":
        raise UcmeslError(f"{path}: holds a {mode!r} run, not a MAP-Elites skill archive "
                          "(pass it as --single)")
    if not len(data):
        raise UcmeslError(f"{path}: the archive holds no elites")
    _check_inputs(path, [e.genome for e in data.elites()])
    return data


def _single_model(path: Path) -> Archive:
    data = load_archive(path)
    mode = data.loop_state.get("mode", "map-elites")
    if mode != "single":
        raise UcmeslError(f"{path}: holds a {mode!r} run, not a `evolve --mode single` one")
    if not data.loop_state.get("population"):
        raise UcmeslError(f"{path}: the single-policy run has no population")
    _check_inputs(path, data.loop_state["population"][:1])
    return data


def _check_inputs(path: Path, genomes: list[Any]) -> None:
    bad = {g.n_in for g in genomes} - {OBS_DIM}
    if bad:
        raise UcmeslError(f"{path}: its skills read {sorted(bad)[0]} inputs, the observation "
                          f"o_t has {OBS_DIM}")


def _policy_model(algo: str) -> Callable[[Path], dict[str, str]]:
    def load(path: Path) -> dict[str, str]:
        from ucmesl_cli.baselines.rl import load_policy

        load_policy(path, algo=algo)  # validates: format, algorithm, observation layout
        return {"path": str(Path(path).resolve())}
    return load


def _selector_model(path: Path) -> tuple[Archive, Any]:
    from ucmesl_cli.storage.selector_file import StaleSelectorError, load_selector, read_selector

    if read_selector(path) is None:
        raise ModelUnavailable(f"needs a trained selector in {path} "
                               f"(`ucmesl train-selector {path}`)")
    data = _archive_model(path)
    try:
        return data, load_selector(path, data)
    except StaleSelectorError as exc:
        raise ModelUnavailable(str(exc)) from None


MODEL_FILES: dict[str, ModelFile] = {
    "archive": ModelFile("--archive", "a MAP-Elites skill archive", _archive_model),
    "selector": ModelFile("--archive", "a skill archive with a trained selector",
                          _selector_model, path_of="archive"),
    "single": ModelFile("--single", "a `evolve --mode single` archive", _single_model),
    "ppo": ModelFile("--ppo", "a `train-baseline ppo` policy file", _policy_model("ppo")),
    "sac": ModelFile("--sac", "a `train-baseline sac` policy file", _policy_model("sac")),
}
"""Model-file key -> option and loader."""


def best_elite(data: Archive) -> Any:
    """The genome of the highest-Q elite (the first in cell order on a tie)."""
    elites = list(data.elites())
    q = np.array([e.quality for e in elites])
    return elites[int(np.argmax(q))].genome


def _frontier_pid(ctx: GroupContext) -> ControllerSpec:
    return ControllerSpec(kind="frontier-pid")


def _best_elite(ctx: GroupContext) -> ControllerSpec:
    return ControllerSpec(kind="skills", genomes=[best_elite(ctx.models["archive"])],
                          rows=np.zeros(ctx.n, dtype=np.int64))


def _random_elite(ctx: GroupContext) -> ControllerSpec:
    genomes = [e.genome for e in ctx.models["archive"].elites()]
    rng = seeds.generator(ctx.cfg.seed, seeds.RANDOM_ELITE, *ctx.stream)
    return ControllerSpec(kind="skills", genomes=genomes,
                          rows=rng.integers(0, len(genomes), ctx.n).astype(np.int64))


def _learned(ctx: GroupContext) -> ControllerSpec:
    from ucmesl_cli.selectors.learned import learned_spec

    data, model = ctx.models["selector"]
    return learned_spec(data, model)


def _rule(ctx: GroupContext) -> ControllerSpec:
    from ucmesl_cli.selectors.switching import rule_spec

    return rule_spec(ctx.models["archive"])


def _policy(kind: str) -> Callable[[GroupContext], ControllerSpec]:
    def build(ctx: GroupContext) -> ControllerSpec:
        # Deterministic actions (the policy's mean) at evaluation.
        return ControllerSpec(kind=kind, params={"path": ctx.models[kind]["path"]})
    return build


def _single_neat(ctx: GroupContext) -> ControllerSpec:
    best = ctx.models["single"].loop_state["population"][0]  # stored best first
    return ControllerSpec(kind="skills", genomes=[best], rows=np.zeros(ctx.n, dtype=np.int64))


METHODS: dict[str, Method] = {
    "learned": Method("UC-MESL (learned)", "learned", _learned, model="selector"),
    "rule": Method("UC-MESL (rule)", "rule", _rule, model="archive"),
    "single-neat": Method("Single NEAT", "skills", _single_neat, model="single",
                          single_policy=True),
    "frontier-pid": Method("Frontier+PID", "frontier-pid", _frontier_pid, single_policy=True),
    "ppo": Method("PPO", "ppo", _policy("ppo"), model="ppo", single_policy=True),
    "sac": Method("SAC", "sac", _policy("sac"), model="sac", single_policy=True),
    "best-elite": Method("Best elite", "skills", _best_elite, model="archive"),
    "random-elite": Method("Random elite", "skills", _random_elite, model="archive"),
}
"""Method name -> Method, in table order."""


def unavailable_code(method: str) -> str | None:
    """Why the controller code of a method cannot be imported here (None: it can)."""
    factory = CONTROLLERS.get(METHODS[method].kind)
    if factory is None:
        return f"controller kind {METHODS[method].kind!r} is not registered"
    if isinstance(factory, str):
        module = factory.split(":")[0]
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            return f"controller module {module} is not installed"
    return None


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes (the identity of a model file in the results)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class Resolved:
    """The methods that will run, those that cannot, and the loaded models."""

    methods: list[str]
    missing: dict[str, str]
    """Method -> why it does not run."""
    models: dict[str, Any]
    identities: dict[str, dict[str, str]]
    """Model key -> ``{"path", "sha256"}`` of each loaded file."""


def resolve_methods(requested: list[str] | None, paths: dict[str, Path | None]) -> Resolved:
    """Load the model files the methods need.

    Args:
        requested: method names (None: every method; those whose model file or controller
            is missing are listed as missing instead of failing).
        paths: model key -> file (None or a missing file: no such model).

    Raises:
        UcmeslError: an unknown method; a method named in ``requested`` whose model is
            missing; a model file that exists but is foreign or damaged; nothing to run.
    """
    explicit = requested is not None
    names = list(METHODS) if requested is None else requested
    for name in names:
        if name not in METHODS:
            raise UcmeslError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")
    missing: dict[str, str] = {}
    models: dict[str, Any] = {}
    identities: dict[str, dict[str, str]] = {}
    run: list[str] = []
    for name in dict.fromkeys(names):
        m = METHODS[name]
        problem = unavailable_code(name)
        if problem is None and m.model is not None and m.model not in models:
            mf = MODEL_FILES[m.model]
            path = paths.get(mf.path_of or m.model)
            if path is None:
                problem = f"needs {mf.option} ({mf.what})"
            elif not Path(path).exists():
                problem = f"needs {mf.option}: {path} not found"
            else:
                try:
                    models[m.model] = mf.load(Path(path))
                except ModelUnavailable as exc:
                    problem = str(exc)
                else:
                    identities[m.model] = {"path": str(path),
                                           "sha256": sha256_file(Path(path))}
        if problem is not None:
            if explicit:
                raise UcmeslError(f"method {name} {problem}")
            missing[name] = problem
        else:
            run.append(name)
    if not run:
        raise UcmeslError("nothing to evaluate: " + "; ".join(
            f"{k} {v}" for k, v in missing.items()))
    return Resolved(methods=run, missing=missing, models=models, identities=identities)
