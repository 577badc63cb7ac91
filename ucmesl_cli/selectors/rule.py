"""Skill selectors over the mission state g_t (Sec. 5.4), and the rule selector (Sec. 5.4.2).

A :class:`Selector` maps the mission state g_t of a batch of robots (and the skill each one
runs) to the archive elite each should run; :class:`~ucmesl_cli.selectors.switching.
SwitchingController` decides *when* to ask it (Alg. 2: dwell time and Rule 1 preemption).
The learned selector of Sec. 5.4.3 is another implementation of the same protocol.

:class:`SkillLibrary` is the frozen archive as the selectors see it: one row per elite with
its cell, normalised descriptor (rho, eta, kappa), Q and per-elite metric means.

:class:`RuleSelector` is the priority-ordered decision tree of Sec. 5.4.2. Every rule's
choice depends only on the archive (Rule 3 also on the skill running), so each is computed
once when the selector is built and a query is a table look-up. The readings of what the
paper leaves open (which elite among many, empty regions, Rule 3's "current descriptor
target") are in ``docs/deviations.md``, "Rule selector and switching".
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ucmesl_cli.config import SelectorConfig
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import G_DIM, G_INDEX
from ucmesl_cli.storage.elites import Elite

RHO, ETA, KAPPA = range(3)
"""Descriptor axes."""

RULES = (1, 2, 3, 4, 5, 6)
"""Rule numbers of Sec. 5.4.2, in priority order."""

RULE_NAMES = {1: "safety override", 2: "low battery", 3: "victim approach",
              4: "victim confirm", 5: "active search", 6: "default"}

TIE = 1e-12
"""Distances closer than this count as equal (ties then go to the higher Q)."""


@runtime_checkable
class Selector(Protocol):
    """Chooses the skill (archive elite index) each robot of a batch should run."""

    def reset(self, n: int) -> None:
        """Start a batch of ``n`` missions."""

    def select(self, g: np.ndarray, current: np.ndarray) -> np.ndarray:
        """(B,) int elite index for mission states g (B, 8), robots running ``current`` (B,)."""


@dataclass
class SkillLibrary:
    """The frozen archive elites, one row per elite (the selector's action space)."""

    cells: np.ndarray
    """(K, 3) int grid cells."""
    descriptors: np.ndarray
    """(K, 3) normalised (rho, eta, kappa) in [0, 1]."""
    quality: np.ndarray
    """(K,) Q of each elite."""
    metrics: dict[str, np.ndarray]
    """Metric name -> (K,) per-elite episode means (``METRIC_NAMES``)."""
    grid: tuple[int, int, int] | None
    """Bins per descriptor axis (None: not known yet; Rule 6 needs it)."""
    genomes: list[Any] | None = None
    """The K skill genomes, in row order (what a controller runs; selectors never read them)."""

    def __post_init__(self) -> None:
        self.cells = np.asarray(self.cells, dtype=np.int64).reshape(-1, 3)
        self.descriptors = np.asarray(self.descriptors, dtype=np.float64).reshape(-1, 3)
        self.quality = np.asarray(self.quality, dtype=np.float64).reshape(-1)
        self.metrics = {k: np.asarray(v, dtype=np.float64).reshape(-1)
                        for k, v in self.metrics.items()}
        self.grid = None if self.grid is None else tuple(int(x) for x in self.grid)
        k = len(self.cells)
        if k == 0:
            raise UcmeslError("the skill library is empty: select from an archive with at "
                              "least one elite")
        if self.descriptors.shape != (k, 3) or self.quality.shape != (k,):
            raise UcmeslError(f"skill library of {k} cells has descriptors "
                              f"{self.descriptors.shape} and quality {self.quality.shape}")
        if self.grid is not None and (len(self.grid) != 3 or np.any(self.cells < 0)
                                      or np.any(self.cells >= np.asarray(self.grid))):
            raise UcmeslError(f"skill library cells lie outside the grid {self.grid}")
        if self.genomes is not None:
            self.genomes = list(self.genomes)
            if len(self.genomes) != k:
                raise UcmeslError(f"skill library of {k} cells has {len(self.genomes)} genomes")
        for name, v in self.metrics.items():
            if v.shape != (k,):
                raise UcmeslError(f"skill library metric {name!r} has shape {v.shape}, "
                                  f"expected ({k},)")

    def __len__(self) -> int:
        return len(self.cells)

    def usable(self, cfg: SelectorConfig) -> np.ndarray:
        """(K,) bool: the elites a selector may choose: those that move and are worth running.

        An elite qualifies when its Q is at least ``cfg.min_quality``, its mean speed at least
        ``cfg.min_mean_speed`` and the stuck rule ended at most ``cfg.max_stuck_rate`` of its
        evaluation episodes (a metric the library lacks does not filter). If no elite
        qualifies, the fastest one(s) stay, so a selector always has a choice.
        """
        ok = self.quality >= cfg.min_quality
        speed = self.metrics.get("mean_speed")
        if speed is not None:
            ok &= speed >= cfg.min_mean_speed
        stuck = self.metrics.get("stuck_rate")
        if stuck is not None:
            ok &= stuck <= cfg.max_stuck_rate + TIE
        if ok.any():
            return ok
        if speed is None:
            return np.ones(len(self), dtype=bool)
        return speed >= speed.max() - TIE

    @classmethod
    def from_elites(cls, elites: Iterable[Elite],
                    grid: Sequence[int] | None = None) -> SkillLibrary:
        """The library of ``elites`` (e.g. ``archive.elites()``) on a grid of ``grid`` bins."""
        elites = list(elites)
        names = sorted(set.intersection(*(set(e.metrics) for e in elites))) if elites else []
        return cls(cells=np.array([e.cell for e in elites], dtype=np.int64).reshape(-1, 3),
                   descriptors=np.array([e.descriptor for e in elites]).reshape(-1, 3),
                   quality=np.array([e.quality for e in elites], dtype=np.float64),
                   metrics={m: np.array([e.metrics[m] for e in elites]) for m in names},
                   grid=grid, genomes=[e.genome for e in elites])

    def to_params(self) -> dict[str, Any]:
        """Plain lists (JSON-like), for a :class:`~ucmesl_cli.mission.controllers.ControllerSpec`."""
        out: dict[str, Any] = {
            "cells": self.cells.tolist(), "descriptors": self.descriptors.tolist(),
            "quality": self.quality.tolist(),
            "metrics": {k: v.tolist() for k, v in self.metrics.items()}}
        if self.grid is not None:
            out["grid"] = list(self.grid)
        return out

    @classmethod
    def from_params(cls, params: dict[str, Any], *, genomes: Sequence[Any] | None = None,
                    grid: Sequence[int] | None = None) -> SkillLibrary:
        """The inverse of :meth:`to_params` (``grid`` when the parameters carry none)."""
        grid = params.get("grid", grid)
        try:
            return cls(cells=params["cells"], descriptors=params["descriptors"],
                       quality=params["quality"], metrics=dict(params.get("metrics", {})),
                       grid=grid, genomes=None if genomes is None else list(genomes))
        except KeyError as exc:
            raise UcmeslError(f"skill library parameters lack {exc}") from None


# --- choosing one elite among candidates ---------------------------------------------------


def box_distance(descriptors: np.ndarray, lo: Sequence[float], hi: Sequence[float]) -> np.ndarray:
    """(K,) Euclidean distance of each descriptor (K, 3) to the closed box [lo, hi]."""
    d = np.asarray(descriptors, dtype=np.float64)
    gap = np.maximum(np.asarray(lo) - d, 0.0) + np.maximum(d - np.asarray(hi), 0.0)
    return np.sqrt(np.sum(gap * gap, axis=1))


def _best(key: np.ndarray, quality: np.ndarray, candidates: np.ndarray) -> int:
    """The candidate with the smallest ``key`` (ties within TIE: higher Q, then lower index)."""
    idx = np.flatnonzero(candidates)
    k = key[idx]
    near = idx[k <= k.min() + TIE]
    return int(near[np.argmax(quality[near])])


def _region(lib: SkillLibrary, inside: np.ndarray, lo: Sequence[float],
            hi: Sequence[float], usable: np.ndarray | None = None) -> np.ndarray:
    """Usable elites of a rule's region; if there are none, the usable elites nearest to its
    box (``usable`` None: every elite is)."""
    usable = np.ones(len(lib), dtype=bool) if usable is None else usable
    inside = inside & usable
    if inside.any():
        return inside
    dist = np.where(usable, box_distance(lib.descriptors, lo, hi), np.inf)
    return dist <= dist.min() + TIE


def minimum_risk_elite(lib: SkillLibrary, usable: np.ndarray | None = None) -> int:
    """Rule 1: the (usable) elite of minimum rho (ties: higher Q)."""
    usable = np.ones(len(lib), dtype=bool) if usable is None else usable
    return _best(lib.descriptors[:, RHO], lib.quality, usable)


def most_efficient_elite(lib: SkillLibrary, usable: np.ndarray | None = None) -> int:
    """Rule 2: the (usable) elite of minimum S_energy, the per-step mean of
    |v| + lambda |omega|."""
    if "S_energy" not in lib.metrics:
        raise UcmeslError("Rule 2 needs each elite's S_energy: the archive lacks that metric")
    usable = np.ones(len(lib), dtype=bool) if usable is None else usable
    return _best(lib.metrics["S_energy"], lib.quality, usable)


def approach_elites(lib: SkillLibrary, cfg: SelectorConfig,
                    usable: np.ndarray | None = None) -> np.ndarray:
    """Rule 3: (K,) the elite to switch to from each running elite.

    Among the elites with rho < 0.25 and eta < 0.35, the one nearest (Euclidean, all three
    axes) to the running skill's descriptor: the cautious approach that changes the running
    behaviour least; a running skill already inside the region is kept.
    """
    d = lib.descriptors
    lo, hi = (0.0, 0.0, 0.0), (cfg.approach_rho, cfg.approach_eta, 1.0)
    cand = _region(lib, (d[:, RHO] < hi[RHO]) & (d[:, ETA] < hi[ETA]), lo, hi, usable)
    out = np.empty(len(lib), dtype=np.int64)
    for k in range(len(lib)):
        out[k] = _best(np.linalg.norm(d - d[k], axis=1), lib.quality, cand)
    return out


def confirm_elite(lib: SkillLibrary, cfg: SelectorConfig,
                  usable: np.ndarray | None = None) -> int:
    """Rule 4: the highest-Q elite with rho < 0.30 and eta < 0.50."""
    d = lib.descriptors
    lo, hi = (0.0, 0.0, 0.0), (cfg.confirm_rho, cfg.confirm_eta, 1.0)
    cand = _region(lib, (d[:, RHO] < hi[RHO]) & (d[:, ETA] < hi[ETA]), lo, hi, usable)
    return _best(-lib.quality, lib.quality, cand)


def search_elite(lib: SkillLibrary, cfg: SelectorConfig,
                 usable: np.ndarray | None = None) -> int:
    """Rule 5: the highest-Q frontier-exploration elite, eta >= 0.65."""
    d = lib.descriptors
    lo, hi = (0.0, cfg.eta_search, 0.0), (1.0, 1.0, 1.0)
    cand = _region(lib, d[:, ETA] >= cfg.eta_search, lo, hi, usable)
    return _best(-lib.quality, lib.quality, cand)


def default_elite(lib: SkillLibrary, cfg: SelectorConfig,
                  usable: np.ndarray | None = None) -> int:
    """Rule 6: the elite of b*'s cell, else the filled cell nearest b* (Euclidean descriptor),
    among the usable elites.

    This is also the initial skill k_0 of Alg. 2 line 2, whatever the selector.
    """
    if lib.grid is None:
        raise UcmeslError("Rule 6 needs the descriptor grid of the skill library")
    usable = np.ones(len(lib), dtype=bool) if usable is None else usable
    b = np.asarray(cfg.default_descriptor, dtype=np.float64)
    grid = np.asarray(lib.grid)
    cell = np.minimum(np.floor(b * grid).astype(np.int64), grid - 1)
    same = np.all(lib.cells == cell, axis=1) & usable
    if same.any():
        return int(np.flatnonzero(same)[0])
    return _best(np.linalg.norm(lib.descriptors - b, axis=1), lib.quality, usable)


# --- the rule selector -------------------------------------------------------------------


def fired_rule(g: np.ndarray, cfg: SelectorConfig) -> np.ndarray:
    """(B,) the first rule of Sec. 5.4.2 (1-6, priority order) that holds for g_t (B, 8)."""
    g = np.asarray(g, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] != G_DIM:
        raise ValueError(f"g must be (B, {G_DIM}), got {g.shape}")
    h = g[:, G_INDEX["hazard"]]
    victim = g[:, G_INDEX["victim_max"]]
    battery = g[:, G_INDEX["battery"]]
    h_global = g[:, G_INDEX["h_global"]]
    conditions = [
        h >= cfg.h_crit,                                            # Rule 1
        battery <= cfg.b_min,                                       # Rule 2
        victim >= cfg.v_approach,                                   # Rule 3
        (victim >= cfg.v_confirm) & (victim < cfg.v_approach),      # Rule 4
        (h_global >= cfg.h_search) & (h < cfg.h_search_hazard),     # Rule 5
    ]
    return np.select(conditions, RULES[:5], default=6).astype(np.int64)


class RuleSelector:
    """The rule-guided selector of Sec. 5.4.2 over a frozen skill library.

    Args:
        cfg: the selector thresholds (``cfg.selector``).
        library: the archive elites.

    Attributes:
        choice: rule -> elite index for Rules 1, 2, 4, 5, 6 (fixed by the archive).
        approach: (K,) Rule 3's elite from each running elite.
    """

    def __init__(self, cfg: SelectorConfig, library: SkillLibrary) -> None:
        self.cfg = cfg
        self.library = library
        self.usable = library.usable(cfg)
        """(K,) the elites the rules choose among (:meth:`SkillLibrary.usable`)."""
        u = self.usable
        self.choice = {1: minimum_risk_elite(library, u), 2: most_efficient_elite(library, u),
                       4: confirm_elite(library, cfg, u), 5: search_elite(library, cfg, u),
                       6: default_elite(library, cfg, u)}
        self.approach = approach_elites(library, cfg, u)
        self._table = np.array([self.choice.get(r, -1) for r in RULES], dtype=np.int64)

    def reset(self, n: int) -> None:
        return None

    def rule(self, g: np.ndarray) -> np.ndarray:
        """(B,) which rule fires for g_t (B, 8)."""
        return fired_rule(g, self.cfg)

    def select_with_rule(self, g: np.ndarray,
                         current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B,) elite index and (B,) rule that chose it."""
        rule = self.rule(g)
        current = np.asarray(current, dtype=np.int64)
        out = self._table[rule - 1]
        three = rule == 3
        out[three] = self.approach[current[three]]
        return out, rule

    def select(self, g: np.ndarray, current: np.ndarray) -> np.ndarray:
        return self.select_with_rule(g, current)[0]


__all__ = ["RULES", "RULE_NAMES", "RuleSelector", "Selector", "SkillLibrary", "box_distance",
           "default_elite", "fired_rule"]
