"""Chunked, seeded, backend-independent mission runs: any controller on any scenario set.

Evolution, normalisation, evaluation and benchmarks all cut their episodes into
:class:`MissionChunk` s, in a fixed order, and map :func:`run_chunk` over them with an
executor. Every episode is seeded from (run seed, stream, its index in the stream) alone
(:func:`ucmesl_cli.streams.episode_seeds`) and draws from streams of its own, so its noise
does not depend on the chunk size, ``compute.batch`` or the slot it ran in: an episode
scores the same, bit for bit, in any layout, and the layout never depends on the backend or
the number of workers. A chunk larger
than its batch keeps the batch full: a finished episode's slot takes the chunk's next
pending episode.

A chunk ships its config as JSON, scenario seeds (worlds are regenerated in the worker,
cheaper than shipping them) and a :class:`~ucmesl_cli.mission.controllers.ControllerSpec`.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ucmesl_cli import seeds, streams
from ucmesl_cli._jit import njit
from ucmesl_cli.config import Config, config_from_json
from ucmesl_cli.mission.controllers import (
    Controller,
    ControllerSpec,
    FunctionController,
    build_controller,
    with_factory,
)
from ucmesl_cli.mission.mission import Mission, run_mission
from ucmesl_cli.parallel.executors import Executor
from ucmesl_cli.sim.batch import Sensing
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.sim.lidar_noise import sample_training_sensing
from ucmesl_cli.sim.world import World
from ucmesl_cli.storage.results_file import EPISODE_KEYS, SWITCHING_KEYS


@dataclass
class ScenarioSet:
    """Which episodes to run: one family, a world seed and sensing conditions per episode."""

    family: str
    """Environment family."""
    seeds: list[int]
    """Scenario seed of each episode's world."""
    sensing: Sensing
    """The episodes' sensing conditions, one row per episode (``outage_rate`` None uses the
    Sec. 7.3 defaults)."""
    training: bool = False
    """Worlds drawn with the training randomisation (Sec. 5.3) instead of the family's."""
    level: str | None = None
    """Degradation level (Sec. 7.2), None for the training randomisation."""

    def __len__(self) -> int:
        return len(self.seeds)

    def subset(self, lo: int, hi: int) -> ScenarioSet:
        """Episodes ``lo:hi``."""
        rows = np.arange(len(self.seeds))[lo:hi]
        return dataclasses.replace(self, seeds=self.seeds[lo:hi], sensing=self.sensing.take(rows))

    def take(self, index: np.ndarray) -> ScenarioSet:
        """The episodes at ``index`` (in that order; repeats allowed)."""
        idx = np.asarray(index, dtype=np.int64)
        return dataclasses.replace(self, seeds=[self.seeds[i] for i in idx],
                                   sensing=self.sensing.take(idx))

    @classmethod
    def for_level(cls, cfg: Config, family: str, level: str, count: int, *,
                  offset: int = 0, base: int | None = None) -> ScenarioSet:
        """``count`` evaluation scenarios of ``family`` at Sec. 7.2 level ``level``, their
        conditions :meth:`Sensing.for_level <ucmesl_cli.sim.batch.Sensing.for_level>`.

        Seeds start at ``base + offset`` (default base: ``cfg.evaluation.eval_seed_base``, a
        range disjoint from training and selector training, App. A.6).
        """
        base = cfg.evaluation.eval_seed_base if base is None else int(base)
        return cls(family=family, seeds=[base + int(offset) + i for i in range(count)],
                   sensing=Sensing.for_level(cfg, [family] * count, level), level=level)

    @classmethod
    def for_training(cls, cfg: Config, seed: int, stream: int, count: int) -> ScenarioSet:
        """The ``count`` training scenarios of ``stream`` (an iteration) under run ``seed``."""
        rng = seeds.generator(seed, seeds.TRAINING_SENSING, stream)
        family = cfg.map_elites.train_family
        sensing = Sensing.from_draws(cfg, family, sample_training_sensing(cfg, count, rng))
        return cls(family=family, seeds=training_scenario_seeds(cfg, seed, stream, count),
                   sensing=sensing, training=True)


def training_scenario_seeds(cfg: Config, seed: int, stream: int, count: int,
                            base: int | None = None) -> list[int]:
    """``count`` scenario seeds of ``stream`` inside the training range (App. A.6)."""
    base = cfg.evaluation.train_seed_base if base is None else base
    start = (int(seed) * 1_000_003 + int(stream) * count) % seeds.SEED_SPAN
    return [base + (start + e) % seeds.SEED_SPAN for e in range(count)]


def training_world_config(cfg: Config) -> Config:
    """``cfg`` with the training family's heat, plumes and water from the Sec. 5.3 ranges."""
    name, me = cfg.map_elites.train_family, cfg.map_elites
    fam = dataclasses.replace(cfg.scenarios.family(name),
                              heat_intensity=tuple(me.train_heat_intensity),
                              plume_sources=tuple(me.train_plume_sources),
                              water_depth=tuple(me.train_water_depth))
    return dataclasses.replace(cfg, scenarios=dataclasses.replace(cfg.scenarios,
                                                                  **{name: fam}))


@dataclass
class MissionChunk:
    """One batch of episodes for one worker."""

    cfg_json: str
    """The resolved config, as JSON."""
    scenarios: ScenarioSet
    """The chunk's episodes."""
    episode_seeds: np.ndarray
    """(n,) uint64 seed of each episode (every sensor, estimation and random-policy draw)."""
    controller: ControllerSpec
    """What drives the robots."""
    ranges: np.ndarray | None = None
    """(3, 2) descriptor p1/p99 (None: the config's App. A.1 values)."""
    blank: tuple[str, ...] = ()
    """Ablation groups zeroed in o_t and g_t."""
    safety: bool | None = None
    """Apply the safety layer (None: ``cfg.safety.enabled``)."""
    steps: int | None = None
    """Episode horizon in control steps (None: ``cfg.steps_per_episode``)."""
    record: bool = False
    """Return the per-step trace too."""
    slots: int | None = None
    """Run the episodes on min(episodes, slots) slots (None: ``cfg.compute.batch``), a
    finished slot taking the next pending episode. Needs a controller with ``reset_slots``
    and no ``record``; otherwise every episode gets its own slot."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Caller's bookkeeping, returned untouched."""


_CONFIGS: dict[str, tuple[Config, Config]] = {}
_WORLDS: OrderedDict[tuple[str, str, bool, int], World] = OrderedDict()
_WORLD_CACHE = 64


def _configs(cfg_json: str) -> tuple[Config, Config]:
    if cfg_json not in _CONFIGS:
        base = config_from_json(cfg_json)
        _CONFIGS[cfg_json] = (base, training_world_config(base))
    return _CONFIGS[cfg_json]


def chunk_worlds(chunk: MissionChunk) -> list[World]:
    """The chunk's worlds (cached per worker: common scenarios are generated once)."""
    cfg, world_cfg = _configs(chunk.cfg_json)
    sc = chunk.scenarios
    out = []
    for s in sc.seeds:
        key = (chunk.cfg_json, sc.family, sc.training, int(s))
        w = _WORLDS.get(key)
        if w is None:
            w = generate_world(sc.family, int(s), world_cfg if sc.training else cfg)
            _WORLDS[key] = w
            if len(_WORLDS) > _WORLD_CACHE:
                _WORLDS.popitem(last=False)
        out.append(w)
    return out


def run_chunk(chunk: MissionChunk) -> dict[str, Any]:
    """Run one chunk's episodes; per-episode ``EPISODE_KEYS`` arrays and ``robot_steps``,
    in the chunk's episode order."""
    cfg, _ = _configs(chunk.cfg_json)
    worlds = chunk_worlds(chunk)
    n = len(worlds)
    slots = max(1, min(int(cfg.compute.batch if chunk.slots is None else chunk.slots), n))
    if slots < n and not chunk.record:
        controller = build_controller(chunk.controller, cfg, slots)
        # Controllers that keep per-episode metrics of their own run one episode per slot.
        if hasattr(controller, "reset_slots") and not hasattr(controller, "episode_metrics"):
            out = _run_refilled(chunk, cfg, worlds, slots, controller)
            out["extra"] = chunk.extra
            return out
    mission = Mission(cfg, worlds, chunk.scenarios.sensing, seed=chunk.episode_seeds,
                      ranges=chunk.ranges, blank=chunk.blank, safety=chunk.safety,
                      record=chunk.record)
    controller = build_controller(chunk.controller, cfg, len(worlds))
    if chunk.record and hasattr(controller, "keep_trace"):
        controller.keep_trace = True  # a switching controller: record the running skill
    res = run_mission(mission, controller, steps=chunk.steps)
    out: dict[str, Any] = {k: np.asarray(res.metrics[k], dtype=np.float64)
                           for k in EPISODE_KEYS}
    out.update(controller_metrics(controller, len(worlds)))
    out["robot_steps"] = res.robot_steps
    out["extra"] = chunk.extra
    if chunk.record:
        out["trace"] = recorded_trace(res, controller, len(worlds))
    return out


SKILL_TRACE_KEYS = ("elite", "cell", "descriptor", "region", "rule", "rule1", "queried",
                    "switched")
"""The running skill's entries of an evaluation trace: a controller that switches skills
gives them (its ``skill_trace(steps, n)``, e.g.
:meth:`~ucmesl_cli.selectors.switching.SwitchingController.skill_trace`), any other
:func:`no_skill_trace`."""


def no_skill_trace(steps: int, n: int) -> dict[str, np.ndarray]:
    """``SKILL_TRACE_KEYS`` of a controller that runs no skill of the archive, (steps, n, ...):
    -1 for the integers, NaN for the descriptor, False for the flags."""
    return {"elite": np.full((steps, n), -1, dtype=np.int64),
            "cell": np.full((steps, n, 3), -1, dtype=np.int64),
            "descriptor": np.full((steps, n, 3), np.nan),
            "region": np.full((steps, n), -1, dtype=np.int64),
            "rule": np.full((steps, n), -1, dtype=np.int64),
            "rule1": np.zeros((steps, n), dtype=bool),
            "queried": np.zeros((steps, n), dtype=bool),
            "switched": np.zeros((steps, n), dtype=bool)}


def recorded_trace(res: Any, controller: Controller, n: int) -> dict[str, np.ndarray]:
    """The mission's per-step trace (``record=True``) with what the controller ran on each
    step (``SKILL_TRACE_KEYS``) and ``confirmed``, (T, n): the steps on which the robot
    confirmed a victim."""
    trace = dict(res.trace or {})
    steps = len(trace["t"]) if "t" in trace else 0
    own = getattr(controller, "skill_trace", None)
    trace.update(own(steps, n) if callable(own) else no_skill_trace(steps, n))
    confirmed = np.zeros((steps, n), dtype=bool)
    if steps and res.robot is not None:
        t = np.asarray(trace["t"], dtype=np.float64).reshape(steps, -1)
        for b, _, _, when in res.robot.confirmed:
            col = t[:, b if t.shape[1] > 1 else 0]
            i = int(np.searchsorted(col, float(when) - 1e-9))
            confirmed[min(i, steps - 1), int(b)] = True
    trace["confirmed"] = confirmed
    return trace


def controller_metrics(controller: Controller, n: int) -> dict[str, np.ndarray]:
    """``SWITCHING_KEYS`` -> (n,) from ``controller.episode_metrics()`` (NaN where absent)."""
    fn = getattr(controller, "episode_metrics", None)
    got = fn() if callable(fn) else {}
    return {k: np.asarray(got[k], dtype=np.float64) if k in got else np.full(n, np.nan)
            for k in SWITCHING_KEYS}


def _run_refilled(chunk: MissionChunk, cfg: Config, worlds: list[World], slots: int,
                  controller: Controller) -> dict[str, Any]:
    """The chunk's episodes on ``slots`` slots: when episodes end, their slots take the next
    pending episodes (lowest slot first, episodes in chunk order). Each episode draws what it
    would have drawn in a slot of its own (its own streams)."""
    n = len(worlds)
    sensing = chunk.scenarios.sensing
    mission = Mission(cfg, worlds[:slots], sensing.take(np.arange(slots)),
                      seed=chunk.episode_seeds[:slots], ranges=chunk.ranges, blank=chunk.blank,
                      safety=chunk.safety)
    horizon = cfg.steps_per_episode if chunk.steps is None else int(chunk.steps)
    episode = np.arange(slots)
    """Episode index each slot runs."""
    metrics: dict[str, np.ndarray] = {k: np.full(n, np.nan) for k in EPISODE_KEYS}
    robot_steps = 0
    pending = slots
    obs, g = mission.reset()
    controller.reset(mission)
    live = np.ones(slots, dtype=bool)
    ended = np.empty(slots, dtype=bool)
    while True:
        any_live, any_ended = _slot_ends(live, mission.done, mission.sim.slot_steps, horizon,
                                         ended)
        if not any_live:
            break
        if any_ended:
            rows = np.flatnonzero(ended)
            res = mission.results(rows)
            for k in EPISODE_KEYS:
                metrics[k][episode[rows]] = res.metrics[k]
            robot_steps += res.robot_steps
            take = rows[:max(0, n - pending)]
            if take.size:
                new = np.arange(pending, pending + take.size)
                pending += take.size
                o, gg = mission.reset_slots(take, [worlds[e] for e in new], sensing.take(new),
                                            chunk.episode_seeds[new])
                obs[take], g[take] = o, gg
                episode[take] = new
                controller.reset_slots(mission, take)
                assign = getattr(controller, "assign", None)
                if assign is not None:
                    assign(take, new)
            live[rows[take.size:]] = False
            if not live.any():
                break
        obs, g, _, _ = mission.step(controller.act(obs, g, mission))
    out: dict[str, Any] = dict(metrics)
    out.update(controller_metrics(controller, n))
    out["robot_steps"] = robot_steps
    return out


@njit(cache=True)
def _slot_ends(live, done, slot_steps, horizon, ended):  # pragma: no cover
    """``ended = live & (done | (slot_steps >= horizon))``; returns ``live.any()`` and
    ``ended.any()``."""
    any_live = False
    any_ended = False
    for b in range(live.size):
        e = live[b] and (done[b] or slot_steps[b] >= horizon)
        ended[b] = e
        any_live = any_live or live[b]
        any_ended = any_ended or e
    return any_live, any_ended


def make_chunks(cfg: Config, scenarios: ScenarioSet, controller: ControllerSpec, *,
                seed: int, stream: int, cfg_json: str | None = None,
                chunk_size: int | None = None, **options: Any) -> list[MissionChunk]:
    """Cut ``scenarios`` into chunks of ``chunk_size`` (default ``cfg.compute.batch``)
    episodes, in order.

    ``controller.rows`` (if any) has one entry per scenario and is cut alongside. Episode
    ``i`` of ``scenarios`` is seeded from (``seed``, ``stream``, ``i``) whatever the chunk
    size. ``options`` are MissionChunk fields (e.g. ``slots=cfg.compute.batch`` with a larger
    ``chunk_size`` keeps the batch full).
    """
    cfg_json = cfg.to_json() if cfg_json is None else cfg_json
    b = cfg.compute.batch if chunk_size is None else int(chunk_size)
    if b < 1:
        raise ValueError(f"chunk_size must be >= 1, got {b}")
    every = streams.episode_seeds(seed, stream, 0, len(scenarios))
    controller = with_factory(controller)  # rebuildable where its package was not imported
    return [MissionChunk(cfg_json=cfg_json, scenarios=scenarios.subset(lo, lo + b),
                         episode_seeds=every[lo:lo + b],
                         controller=controller.subset(lo, lo + b), **options)
            for lo in range(0, len(scenarios), b)]


def run_chunks(executor: Executor, chunks: Sequence[MissionChunk], *,
               progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """Results of every chunk, in order; ``progress(episodes_done)`` after each wave."""
    if progress is None:
        return executor.map(run_chunk, list(chunks))
    out: list[dict[str, Any]] = []
    wave = max(1, executor.workers)
    done = 0
    for start in range(0, len(chunks), wave):
        part = executor.map(run_chunk, list(chunks[start: start + wave]))
        out += part
        done += sum(len(c.scenarios) for c in chunks[start: start + wave])
        progress(done)
    return out


def concat(results: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Per-episode arrays of several chunk results, joined in order."""
    return {k: np.concatenate([r[k] for r in results]) for k in EPISODE_KEYS}


def run_controller(cfg: Config, controller: Controller | Callable[..., np.ndarray],
                   scenarios: ScenarioSet, *, seed: int = 0, stream: int = seeds.EVALUATION,
                   blank: Sequence[str] = (), safety: bool | None = None,
                   steps: int | None = None) -> dict[str, np.ndarray]:
    """Run a user's own controller over ``scenarios`` in this process; per-episode metrics.

    The episodes are cut and seeded exactly as :func:`make_chunks` does, so a controller
    run here meets the same worlds and sensor noise as the built-in methods evaluated on the
    same scenario set, seed and stream.

    Args:
        cfg: resolved config.
        controller: a :class:`~ucmesl_cli.mission.controllers.Controller`, or a function
            ``fn(obs, g) -> (B, 2)``; it is reset at the start of every chunk.
        scenarios: which episodes (e.g. ``ScenarioSet.for_level(cfg, "rubble", "low", 30)``).
        seed: run seed of the episode seeds.
        stream: seed stream of the episodes.
        blank: ablation groups zeroed in o_t and g_t.
        safety: apply the safety layer (default ``cfg.safety.enabled``).
        steps: episode horizon in control steps (default ``cfg.steps_per_episode``).

    Returns:
        ``EPISODE_KEYS`` -> (n,) arrays, in scenario order.
    """
    if not isinstance(controller, Controller):
        controller = FunctionController(controller)
    chunks = make_chunks(cfg, scenarios, ControllerSpec(kind="user"), seed=seed, stream=stream)
    out = []
    for chunk in chunks:
        worlds = chunk_worlds(chunk)
        mission = Mission(cfg, worlds, chunk.scenarios.sensing,
                          seed=chunk.episode_seeds, blank=tuple(blank), safety=safety)
        res = run_mission(mission, controller, steps=steps)
        out.append({k: np.asarray(res.metrics[k], dtype=np.float64) for k in EPISODE_KEYS})
    return concat(out)
