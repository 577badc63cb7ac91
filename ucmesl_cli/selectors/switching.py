"""Online hierarchical skill switching (Sec. 5.4, Alg. 2) and its analysis (Sec. 7.9).

:class:`SwitchingController` is Alg. 2 for a batch of robots: each robot starts on the
Rule 6 default skill (line 2); on every control step it asks the selector for a skill when
the dwell time tau_dwell has passed since its last switch or Rule 1 fires (h_t >= h_crit,
line 11), keeps its skill otherwise (line 17), and runs the chosen frozen elite on o_t
(line 19). One compiled forward pass (:class:`~ucmesl_cli.skills.network.NetworkBatch`)
serves the whole batch, each row on its own skill. The mission's safety layer is applied
afterwards inside ``Mission.step`` (line 20). Switches are reported to the mission, which
turns them into ``switches_per_min``.

:func:`rule_spec` names the rule-selector controller (kind ``"rule"``) for a worker;
:func:`switching_analysis` computes the Sec. 7.9 switching figures from a controller trace.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

from ucmesl_cli.config import Config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import G_INDEX
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.mission.runner import no_skill_trace
from ucmesl_cli.selectors.rule import RuleSelector, Selector, SkillLibrary, default_elite
from ucmesl_cli.skills.network import NetworkBatch
from ucmesl_cli.storage.elites import Elite, EliteGrid

if TYPE_CHECKING:
    from ucmesl_cli.mission.mission import Mission

CLOCK_TOLERANCE = 1e-6
"""Seconds of float drift allowed when comparing the mission clock with tau_dwell."""

SWITCH_WINDOW = 2.0
"""Sec. 7.9 analysis: a switch co-occurs with a change within +- this many s (ours)."""
CHANGE_LOOKBACK = 5.0
"""Sec. 7.9 analysis: a signal's change at t is measured against its value this many s
before (ours)."""
CHANGE_THRESHOLD = 0.1
"""Sec. 7.9 analysis: "> 10% change" is an absolute change above this on the [0, 1] scale
(ours)."""
CHANGE_SIGNALS = ("hazard", "victim_max", "h_global")
"""The Sec. 7.9 signals {h_t, v_t^max, H_global} (g_t names)."""
REGIONS = ("frontier exploration", "confirmation / approach", "other / mixed")
"""Behaviour regions of an elite's normalised descriptor (Sec. 7.9, Figure 1), by index:
frontier exploration (eta > 0.60, rho < 0.35), confirmation and approach (eta < 0.40,
rho < 0.35), everything else."""
DEFAULT_RULE = 6
"""The rule of the skill a robot starts on (Alg. 2 line 2: k_0 is the Rule 6 default)."""


def behaviour_region(descriptor: np.ndarray) -> np.ndarray:
    """(...,) ``REGIONS`` index of each (..., 3) normalised descriptor (rho, eta, kappa)."""
    d = np.asarray(descriptor, dtype=np.float64)
    rho, eta = d[..., 0], d[..., 1]
    region = np.full(rho.shape, 2, dtype=np.int64)
    region[(eta > 0.60) & (rho < 0.35)] = 0
    region[(eta < 0.40) & (rho < 0.35)] = 1
    return region


class SwitchingController:
    """Alg. 2: per-robot skill switching with dwell hysteresis and Rule 1 preemption.

    Args:
        cfg: resolved config (``cfg.selector`` thresholds and tau_dwell, ``cfg.robot`` limits).
        elites: the frozen archive, as a :class:`SkillLibrary` with genomes or as archive
            elites (``archive.elites()``; their grid is ``cfg.descriptor.grid``).
        selector: who chooses skills; None is the rule selector of Sec. 5.4.2. Its answer is
            used only for the robots due a query this step.
        dwell: enforce tau_dwell; False queries the selector on every step (the "no dwell
            hysteresis" ablation of Table 3).
        trace: keep a per-step trace (:meth:`trace`) for the Sec. 7.9 analysis.
    """

    def __init__(self, cfg: Config, elites: SkillLibrary | Iterable[Elite],
                 selector: Selector | None = None, *, dwell: bool = True,
                 trace: bool = False) -> None:
        library = (elites if isinstance(elites, SkillLibrary)
                   else SkillLibrary.from_elites(elites, cfg.descriptor.grid))
        if library.grid is None:
            library = dataclasses.replace(library, grid=cfg.descriptor.grid)
        if library.genomes is None:
            raise UcmeslError("a switching controller needs the elites' genomes")
        self.cfg = cfg
        self.library = library
        self.selector = RuleSelector(cfg.selector, library) if selector is None else selector
        self.dwell = bool(dwell)
        self.dwell_time = float(cfg.selector.dwell_time)
        self.h_crit = float(cfg.selector.h_crit)
        self.net = NetworkBatch.from_genomes(library.genomes, v_max=cfg.robot.v_max,
                                             omega_max=cfg.robot.omega_max)
        usable = library.usable(cfg.selector)
        self.default = default_elite(library, cfg.selector, usable)
        """Alg. 2 line 2: k_0, the Rule 6 default skill (for any selector)."""
        self.recovery_time = float(cfg.selector.recovery_time)
        self.stuck_radius = float(cfg.episode.stuck_radius)
        idx = np.flatnonzero(usable)
        self.recovery_order = idx[np.lexsort((idx, -library.quality[idx]))]
        """Usable elites, best Q first: the skills a stuck robot tries in turn."""
        self._anchor = np.zeros((0, 2))
        """(B, 2) estimated position where each robot last moved stuck_radius away from."""
        self._t_anchor = np.zeros(0)
        self._tries = np.zeros(0, dtype=np.int64)
        self.recoveries = np.zeros(0, dtype=np.int64)
        """(B,) stuck recoveries of each robot's episode."""
        self.keep_trace = bool(trace)
        self.dt = float(cfg.episode.dt)
        self.current = np.zeros(0, dtype=np.int64)
        """(B,) elite index each robot runs."""
        self.t_switch = np.zeros(0, dtype=np.float64)
        """(B,) mission time of each robot's last switch (Alg. 2 line 3)."""
        self._trace: dict[str, list[np.ndarray]] = {}
        self._signals: dict[str, list[np.ndarray]] = {}
        """What :meth:`episode_metrics` needs, kept on every step (a few (B,) rows)."""
        self._fired = np.zeros(0, dtype=np.int64)
        """(B,) the rule that chose each robot's running skill (rule selectors, traced)."""

    def reset(self, mission: Mission) -> None:
        n = mission.n
        self.current = np.full(n, self.default, dtype=np.int64)
        self.t_switch = np.full(n, mission.t, dtype=np.float64)
        self.selector.reset(n)
        self._trace = {}
        self._signals = {}
        self._fired = np.full(n, DEFAULT_RULE, dtype=np.int64)
        self._anchor = (np.array(mission.belief.est_pose[:, :2], dtype=np.float64, copy=True)
                        if self.recovery_time > 0 else np.zeros((n, 2)))
        self._t_anchor = np.full(n, mission.t, dtype=np.float64)
        self._tries = np.zeros(n, dtype=np.int64)
        self.recoveries = np.zeros(n, dtype=np.int64)

    def _recover(self, now: np.ndarray, mission: Mission, rule1: np.ndarray) -> np.ndarray:
        """(B,) the elite each stuck robot switches to now, -1 for the others.

        Stuck: the robot's own position estimate has stayed within ``stuck_radius`` of where
        it was ``recovery_time`` s ago. Such a robot takes the next usable elite in order of
        Q (never the one it runs), and its clock starts again. Rule 1 goes first: a robot whose
        hazard reading makes it query keeps the Rule 1 choice.
        """
        n = len(self.current)
        out = np.full(n, -1, dtype=np.int64)
        if self.recovery_time <= 0 or len(self.recovery_order) < 2:
            return out
        pos = np.asarray(mission.belief.est_pose[:, :2], dtype=np.float64)
        now = np.broadcast_to(np.asarray(now, dtype=np.float64), (n,))
        moved = np.hypot(*(pos - self._anchor).T) >= self.stuck_radius
        self._anchor[moved] = pos[moved]
        self._t_anchor[moved] = now[moved]
        stuck = (~moved & ~mission.done & ~rule1
                 & (now - self._t_anchor >= self.recovery_time - CLOCK_TOLERANCE))
        order = self.recovery_order
        for b in np.flatnonzero(stuck):
            k = order[self._tries[b] % len(order)]
            if k == self.current[b]:
                self._tries[b] += 1
                k = order[self._tries[b] % len(order)]
            self._tries[b] += 1
            out[b] = k
            self._anchor[b] = pos[b]
            self._t_anchor[b] = now[b]
            self.recoveries[b] += 1
        return out

    def act(self, obs: np.ndarray, g: np.ndarray, mission: Mission) -> np.ndarray:
        g = np.asarray(g, dtype=np.float64)
        now = mission.t
        rule1 = g[:, G_INDEX["hazard"]] >= self.h_crit
        if self.dwell:
            due = now - self.t_switch >= self.dwell_time - CLOCK_TOLERANCE
        else:
            due = np.ones(len(g), dtype=bool)
        query = due | rule1  # Alg. 2 line 11
        chosen = self.current
        if query.any():
            chosen = np.where(query, np.asarray(self.selector.select(g, self.current),
                                                dtype=np.int64), self.current)
        recover = self._recover(now, mission, rule1)
        chosen = np.where(recover >= 0, recover, chosen)
        switched = chosen != self.current  # lines 13-15
        self.t_switch = np.where(switched, now, self.t_switch)
        self.current = chosen
        mission.note_switches(switched)
        active = ~mission.done
        row = {"active": active, "switched": switched & active}
        for name in CHANGE_SIGNALS:
            row[name] = g[:, G_INDEX[name]]
        for k, v in row.items():
            self._signals.setdefault(k, []).append(np.array(v, copy=True))
        if self.keep_trace:
            self._record(now, g, query, rule1, switched, active)
        return self.net.forward(obs, self.current)  # line 19

    def _record(self, now: float, g: np.ndarray, query: np.ndarray, rule1: np.ndarray,
                switched: np.ndarray, active: np.ndarray) -> None:
        row = {"t": np.asarray(now), "active": active, "skill": self.current,
               "cell": self.library.cells[self.current],
               "descriptor": self.library.descriptors[self.current], "g": g,
               "queried": query & active, "rule1": rule1 & active,
               "switched": switched & active}
        for name in CHANGE_SIGNALS:
            row[name] = g[:, G_INDEX[name]]
        rule = getattr(self.selector, "rule", None)
        if callable(rule):
            holds = np.asarray(rule(g), dtype=np.int64)
            row["rule"] = holds
            self._fired = np.where(query, holds, self._fired)
            row["fired_rule"] = self._fired
        for k, v in row.items():
            self._trace.setdefault(k, []).append(np.array(v, copy=True))

    def trace(self) -> dict[str, np.ndarray]:
        """The per-step trace: ``t`` (T,), and (T, B, ...) ``active``, ``skill`` (the running
        elite's library row), ``cell``, ``descriptor``, ``g``, ``hazard`` (h_t),
        ``victim_max`` (v_t^max), ``h_global``, ``queried``, ``rule1`` (h_t >= h_crit: Rule 1
        made the robot query whatever the dwell time), ``switched`` and, for rule selectors,
        ``rule`` (the rule that holds on g_t) and ``fired_rule`` (the rule that chose the
        running skill at the latest query; ``DEFAULT_RULE`` before the first)."""
        if not self.keep_trace:
            raise UcmeslError("this controller keeps no trace: build it with trace=True")
        return {k: np.stack(v) for k, v in self._trace.items()}

    def skill_trace(self, steps: int, n: int) -> dict[str, np.ndarray]:
        """What each robot ran on each step (:func:`skill_trace`), for an evaluation trace."""
        return skill_trace(self, steps, n)

    def episode_metrics(self) -> dict[str, np.ndarray]:
        """Sec. 7.9 figures of the episodes run since :meth:`reset`, (B,) each.

        ``switches`` (count) and ``switch_cooccurrence``, the fraction of the episode's
        switches that co-occur with a context change (:func:`switching_analysis`; NaN for an
        episode without a switch). The chunk runner merges them into the episode metrics.
        """
        n = len(self.current)
        if not self._signals:
            return {"switches": np.zeros(n), "switch_cooccurrence": np.full(n, np.nan)}
        signals = {k: np.stack(v) for k, v in self._signals.items()}
        a = switching_analysis(signals, self.dt)
        return {"switches": a["switches"], "switch_cooccurrence": a["fraction"]}


def switching_analysis(trace: dict[str, np.ndarray], dt: float, *,
                       window: float = SWITCH_WINDOW, lookback: float = CHANGE_LOOKBACK,
                       threshold: float = CHANGE_THRESHOLD) -> dict[str, Any]:
    """Sec. 7.9: switch frequency and the share of switches that follow a context change.

    A signal x of {h_t, v_t^max, H_global} *changes* at step t when
    ``|x_t - x_{t-L}| > threshold`` (L = ``lookback`` s; before L the first value stands in).
    A switch at step s *co-occurs* with a change when any signal changes at some active step
    within ``s +- window`` s.

    Args:
        trace: :meth:`SwitchingController.trace` (``active``, ``switched`` and the three
            signals, each (T, B)).
        dt: control step in s (``cfg.episode.dt``).
        window: half-width of the co-occurrence window in s.
        lookback: lag of the change test in s.
        threshold: absolute change on the [0, 1] scale that counts ("> 10%").

    Returns:
        Per-episode (B,) arrays ``switches``, ``minutes``, ``switches_per_min``,
        ``co_occurring`` and ``fraction`` (NaN without switches), and the pooled ``fraction``
        over all switches of the batch as ``fraction_all`` (NaN without any).
    """
    active = np.asarray(trace["active"], dtype=bool)
    switched = np.asarray(trace["switched"], dtype=bool) & active
    n_t = active.shape[0]
    lag = int(round(lookback / dt))
    half = int(round(window / dt))
    past = np.maximum(np.arange(n_t) - lag, 0)
    change = np.zeros(active.shape, dtype=bool)
    for name in CHANGE_SIGNALS:
        x = np.asarray(trace[name], dtype=np.float64)
        change |= np.abs(x - x[past]) > threshold
    change &= active
    # near[t] = some change within [t - half, t + half]: a running count over the steps.
    count = np.concatenate([np.zeros((1, change.shape[1])), np.cumsum(change, axis=0)])
    hi = np.minimum(np.arange(n_t) + half + 1, n_t)
    lo = np.maximum(np.arange(n_t) - half, 0)
    near = (count[hi] - count[lo]) > 0
    switches = switched.sum(axis=0).astype(np.float64)
    co = (switched & near).sum(axis=0).astype(np.float64)
    minutes = active.sum(axis=0) * dt / 60.0
    with np.errstate(invalid="ignore", divide="ignore"):
        per_min = np.where(minutes > 0, switches / np.maximum(minutes, 1e-300), np.nan)
        fraction = np.where(switches > 0, co / np.maximum(switches, 1.0), np.nan)
    total = switches.sum()
    return {"switches": switches, "minutes": minutes, "switches_per_min": per_min,
            "co_occurring": co, "fraction": fraction,
            "fraction_all": float(co.sum() / total) if total else float("nan")}


def skill_trace(controller: Any, steps: int, n: int) -> dict[str, np.ndarray]:
    """What each robot ran on each step, (steps, n, ...) arrays for an evaluation trace.

    ``elite`` (library row of the running elite, i.e. its position in
    ``archive.elites()``), ``cell`` (3,), ``descriptor`` (3,) normalised, ``region``
    (``REGIONS`` index of the descriptor), ``rule`` (the Sec. 5.4.2 rule that chose the
    running skill: rule selector only), ``rule1`` (h_t >= h_crit: a Rule 1 query whatever
    the dwell time), ``queried`` and ``switched``. A controller that keeps no skill trace
    (it does not switch skills) gives -1 for the integers, NaN for the descriptor and False
    for the flags; so does ``rule`` for a selector without rules (the learned one).
    """
    fill = no_skill_trace(steps, n)
    if not getattr(controller, "keep_trace", False):
        return fill
    tr = controller.trace()
    got = {"elite": tr.get("skill"), "cell": tr.get("cell"), "descriptor": tr.get("descriptor"),
           "region": None if "descriptor" not in tr else behaviour_region(tr["descriptor"]),
           "rule": tr.get("fired_rule"), "rule1": tr.get("rule1"), "queried": tr.get("queried"),
           "switched": tr.get("switched")}
    for key, value in got.items():
        if value is not None:
            m = min(steps, len(value))
            fill[key][:m] = value[:m]
    return fill


# --- naming the controller for a worker ---------------------------------------------------


def rule_spec(source: Any, *, dwell: bool = True) -> ControllerSpec:
    """The ``"rule"`` controller spec for an archive's elites.

    Args:
        source: an :class:`~ucmesl_cli.storage.archive_file.Archive` (``load_archive``),
            a grid of elites (:class:`~ucmesl_cli.storage.elites.EliteGrid`, e.g. a run's
            ``SkillArchive``), or an iterable of :class:`~ucmesl_cli.storage.elites.Elite`
            (grid from the config when run).
        dwell: enforce tau_dwell (False: the "no dwell hysteresis" ablation).

    Returns:
        A spec whose genomes are the elites' genomes in cell order and whose params hold
        their cells, descriptors, Q and metrics as plain lists.
    """
    archive = getattr(source, "elite_grid", source)
    if isinstance(archive, EliteGrid):
        library = SkillLibrary.from_elites(archive.elites(), archive.grid)
    else:
        library = SkillLibrary.from_elites(source)
    params = library.to_params()
    params["dwell"] = bool(dwell)
    return ControllerSpec(kind="rule", params=params, genomes=list(library.genomes or []))


def rule_controller(spec: ControllerSpec, cfg: Config, n: int) -> SwitchingController:
    """Registry factory of kind ``"rule"``: Alg. 2 with the rule selector of Sec. 5.4.2."""
    library = SkillLibrary.from_params(spec.params, genomes=spec.genomes,
                                       grid=cfg.descriptor.grid)
    return SwitchingController(cfg, library, RuleSelector(cfg.selector, library),
                               dwell=bool(spec.params.get("dwell", True)))


__all__ = ["CHANGE_LOOKBACK", "CHANGE_SIGNALS", "CHANGE_THRESHOLD", "DEFAULT_RULE", "REGIONS",
           "SWITCH_WINDOW", "SwitchingController", "behaviour_region",
           "rule_controller", "rule_spec", "skill_trace", "switching_analysis"]
