"""Alg. 2 online switching: dwell hysteresis, Rule 1 preemption, one forward pass, metrics."""

from __future__ import annotations

import dataclasses
import pickle
from types import SimpleNamespace

import numpy as np
import pytest

from tests.selectors.skill_helpers import (
    GRID,
    ROWS,
    crafted_archive,
    crafted_elites,
    skill_genomes,
)
from ucmesl_cli.config import load_config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.mission.controllers import CONTROLLERS, ControllerSpec, build_controller
from ucmesl_cli.mission.mission import Mission, run_mission
from ucmesl_cli.mission.runner import (
    SKILL_TRACE_KEYS,
    ScenarioSet,
    make_chunks,
    no_skill_trace,
    run_chunk,
)
from ucmesl_cli.selectors.switching import (
    SwitchingController,
    behaviour_region,
    rule_spec,
    skill_trace,
    switching_analysis,
)
from ucmesl_cli.sim.batch import Sensing
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.skills.network import NetworkBatch, forward_reference
from ucmesl_cli.storage.archive_file import HISTORY_COLUMNS, load_archive, save_archive
from ucmesl_cli.storage.results_file import EPISODE_KEYS

CFG = load_config("smoke")
GENOMES = skill_genomes(len(ROWS))
ELITES = crafted_elites(GENOMES)
DT = CFG.episode.dt


class Clock:
    """The parts of a Mission a controller reads, with a clock the test advances."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.t = 0.0
        self.done = np.zeros(n, dtype=bool)
        self.switches = np.zeros(n, dtype=np.int64)
        self.belief = SimpleNamespace(est_pose=np.zeros((n, 3)))

    def note_switches(self, switched: np.ndarray) -> None:
        self.switches += switched & ~self.done


class Fixed:
    """A selector that always answers the same skills."""

    def __init__(self, choice):
        self.choice = np.asarray(choice)

    def reset(self, n):
        return None

    def select(self, g, current):
        return self.choice.copy()


class Cycling:
    """A selector that always answers the next skill."""

    def __init__(self, k):
        self.k = k

    def reset(self, n):
        return None

    def select(self, g, current):
        return (current + 1) % self.k


def g_state(*, hazard=0.1, victim=0.1, battery=0.9, h_global=0.3):
    g = np.zeros(8)
    g[4], g[5], g[6], g[1] = hazard, victim, battery, h_global
    return g


def schedule(step: int) -> np.ndarray:
    """g_t of three robots at control step ``step``.

    Robot 0: default state, then a victim peak (Rule 3) from 1 s on.
    Robot 1: default state, a heat pocket (Rule 1) from 3 s to 4 s, then default again.
    Robot 2: in a heat pocket from the start.
    """
    return np.stack([
        g_state(victim=0.9) if step >= 10 else g_state(),
        g_state(hazard=0.8) if 30 <= step < 40 else g_state(),
        g_state(hazard=0.9),
    ])


def drive(controller, steps: int, n: int = 3, *, speed=0.3,
          g=schedule) -> tuple[np.ndarray, Clock]:
    """Skills run per step (steps, n) when ``g`` drives ``controller``, each robot's position
    estimate moving at ``speed`` m/s (a scalar or one per robot) along x."""
    clock = Clock(n)
    controller.reset(clock)
    obs = np.random.default_rng(0).normal(size=(n, OBS_DIM))
    skills = []
    for k in range(steps):
        controller.act(obs, g(k), clock)
        skills.append(controller.current.copy())
        clock.t += DT  # accumulated like the simulator's clock
        clock.belief.est_pose[:, 0] += np.asarray(speed) * DT
    return np.array(skills), clock


def test_initial_skill_is_the_rule_6_default():
    c = SwitchingController(CFG, ELITES)
    c.reset(Clock(4))
    assert c.current.tolist() == [4, 4, 4, 4]


def test_dwell_holds_the_skill_for_15_s_and_rule_1_preempts():
    assert CFG.selector.dwell_time == 15.0
    skills, clock = drive(SwitchingController(CFG, ELITES), 200)
    # Robot 0: the victim rule holds from 1 s, but the switch waits for 15 s of dwell.
    assert (skills[:150, 0] == 4).all() and (skills[150:, 0] == 1).all()
    # Robot 1: Rule 1 switches at once at 3 s; the default comes back only 15 s later.
    assert (skills[:30, 1] == 4).all()
    assert (skills[30:180, 1] == 0).all() and (skills[180:, 1] == 4).all()
    # Robot 2: Rule 1 from the first step.
    assert (skills[:, 2] == 0).all()
    assert clock.switches.tolist() == [1, 2, 1]


def test_without_dwell_the_selector_is_followed_at_once():
    skills, clock = drive(SwitchingController(CFG, ELITES, dwell=False), 60)
    assert (skills[:10, 0] == 4).all() and (skills[10:, 0] == 1).all()
    assert (skills[:30, 1] == 4).all() and (skills[30:40, 1] == 0).all()
    assert (skills[40:, 1] == 4).all()
    assert clock.switches.tolist() == [1, 2, 1]


def test_finished_episodes_count_no_switches():
    c = SwitchingController(CFG, ELITES, dwell=False)
    clock = Clock(2)
    c.reset(clock)
    clock.done[1] = True
    c.act(np.zeros((2, OBS_DIM)), np.stack([g_state(hazard=0.9)] * 2), clock)
    assert clock.switches.tolist() == [1, 0]


def test_one_forward_pass_gives_each_robot_its_own_skill():
    choice = np.array([2, 0, 6, 2, 5])
    c = SwitchingController(CFG, ELITES, Fixed(choice), dwell=False)
    clock = Clock(5)
    c.reset(clock)
    obs = np.random.default_rng(1).normal(size=(5, OBS_DIM))
    action = c.act(obs, np.stack([g_state()] * 5), clock)
    for r, k in enumerate(choice):
        alone = NetworkBatch.from_genomes([GENOMES[k]], v_max=CFG.robot.v_max,
                                          omega_max=CFG.robot.omega_max)
        np.testing.assert_allclose(action[r], alone.forward(obs[r:r + 1], np.array([0]))[0],
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            action[r], forward_reference(GENOMES[k], obs[r], v_max=CFG.robot.v_max,
                                         omega_max=CFG.robot.omega_max), atol=1e-9)
    assert len({tuple(a) for a in action[[0, 1, 2]]}) == 3


def test_trace_records_the_chosen_cell_and_mission_state():
    c = SwitchingController(CFG, ELITES, trace=True)
    clock = Clock(3)
    c.reset(clock)
    obs = np.zeros((3, OBS_DIM))
    for k in range(35):
        c.act(obs, schedule(k), clock)
        clock.t += DT
    tr = c.trace()
    assert tr["t"].shape == (35,) and tr["cell"].shape == (35, 3, 3)
    assert tr["cell"][-1].tolist() == [list(ELITES[4].cell), list(ELITES[0].cell),
                                       list(ELITES[0].cell)]
    np.testing.assert_array_equal(tr["descriptor"][-1, 1], ELITES[0].descriptor)
    assert tr["rule"][-1].tolist() == [3, 1, 1]
    # The rule that chose the running skill: robot 0 is never due a query within 3.5 s (it
    # keeps k_0, the Rule 6 default), robot 1 asks under Rule 1 from 3 s, robot 2 always.
    assert tr["fired_rule"][-1].tolist() == [6, 1, 1]
    assert tr["fired_rule"][:30, 1].tolist() == [6] * 30
    assert tr["rule1"][:, 0].sum() == 0 and tr["rule1"][:, 2].all()
    assert tr["rule1"][:, 1].nonzero()[0].tolist() == list(range(30, 35))
    assert tr["switched"][:, 1].nonzero()[0].tolist() == [30]
    np.testing.assert_array_equal(tr["hazard"], tr["g"][:, :, 4])
    np.testing.assert_array_equal(tr["victim_max"], tr["g"][:, :, 5])
    np.testing.assert_array_equal(tr["h_global"], tr["g"][:, :, 1])
    with pytest.raises(UcmeslError, match="trace"):
        SwitchingController(CFG, ELITES).trace()


def test_switching_analysis_on_a_hand_made_trace():
    """dt = 1 s, changes against the value 5 s before, window +-2 s.

    Episode 0 (20 s): h_t steps 0.1 -> 0.5 at 10 s, a change on steps 10-14; switches at 3
    (nothing within 1-5), 8 (change at 10), 12 (change), 18 (nothing within 16-19): 2 of 4.
    Episode 1 (active 10 s): H_global dips 0.90 -> 0.85 at 5 s (no change); a switch at 6
    (not co-occurring) and one flagged at 15, after the episode ended (ignored): 0 of 1.
    """
    t_n = 20
    hazard = np.full((t_n, 2), 0.1)
    hazard[10:, 0] = 0.5
    h_global = np.full((t_n, 2), 0.9)
    h_global[5:, 1] = 0.85
    switched = np.zeros((t_n, 2), dtype=bool)
    switched[[3, 8, 12, 18], 0] = True
    switched[[6, 15], 1] = True
    active = np.ones((t_n, 2), dtype=bool)
    active[10:, 1] = False
    trace = {"active": active, "switched": switched, "hazard": hazard, "h_global": h_global,
             "victim_max": np.zeros((t_n, 2))}
    out = switching_analysis(trace, 1.0, window=2.0, lookback=5.0, threshold=0.1)
    assert out["switches"].tolist() == [4, 1]
    assert out["co_occurring"].tolist() == [2, 0]
    np.testing.assert_allclose(out["switches_per_min"], [12.0, 6.0])
    np.testing.assert_allclose(out["fraction"], [0.5, 0.0])
    assert out["fraction_all"] == pytest.approx(0.4)
    # A +-4 s window also reaches the last change (14 s) from the switch at 18 s, not from 3 s.
    wide = switching_analysis(trace, 1.0, window=4.0)
    assert wide["co_occurring"].tolist() == [3, 0]


def test_rule_kind_is_registered_and_its_spec_is_plain_and_picklable():
    assert CONTROLLERS["rule"] == "ucmesl_cli.selectors.switching:rule_controller"
    spec = rule_spec(crafted_archive(GENOMES), dwell=False)
    assert spec.kind == "rule" and spec.params["dwell"] is False
    assert spec.params["grid"] == list(GRID) and len(spec.genomes) == len(ROWS)
    assert isinstance(spec.params["descriptors"][0][0], float)
    spec = pickle.loads(pickle.dumps(spec))
    c = build_controller(spec, CFG, 3)
    assert isinstance(c, SwitchingController) and c.dwell is False
    # The archive keeps cell order: elites 1 (cell (2, 3, 1)) and 2 (cell (1, 2, 6)) swap rows.
    assert c.library.cells[:3].tolist() == [[0, 8, 2], [1, 2, 6], [2, 3, 1]]
    assert c.selector.choice == {1: 0, 2: 6, 4: 3, 5: 5, 6: 4}
    assert c.selector.approach.tolist() == [2, 1, 2, 2, 2, 1, 2]


def test_rule_spec_from_a_loaded_archive_file(tmp_path):
    path = tmp_path / "skills.h5"
    save_archive(path, crafted_archive(GENOMES), CFG.to_json(),
                 {"rho": [0.0, 1.0], "eta": [0.0, 1.0], "kappa": [1.0, 9.0]},
                 {c: np.zeros(0) for c in HISTORY_COLUMNS},
                 {"iteration": 0, "rng_state": np.random.default_rng(0).bit_generator.state})
    data = load_archive(path)
    for source in (data, data.elites()):
        spec = rule_spec(source)
        assert spec.params["dwell"] is True
        c = build_controller(spec, CFG, 2)
        assert c.selector.choice == {1: 0, 2: 6, 4: 3, 5: 5, 6: 4}
        assert c.library.genomes[0].conns.tobytes() == GENOMES[0].conns.tobytes()


def _mission(cfg, n=2, seed=0):
    worlds = [generate_world("rubble", s, cfg) for s in range(n)]
    return Mission(cfg, worlds, Sensing.for_level(cfg, worlds, "low"), seed=seed)


def test_switches_are_counted_in_the_mission_metrics():
    """A selector that always wants another skill switches on every active step."""
    c = SwitchingController(CFG, ELITES, Cycling(len(ELITES)), dwell=False, trace=True)
    res = run_mission(_mission(CFG), c)
    steps = res.metrics["steps"]
    assert (steps > 0).all()
    np.testing.assert_array_equal(c.trace()["switched"].sum(axis=0), steps)
    np.testing.assert_allclose(res.metrics["switches_per_min"], 60.0 / DT)


def test_rule_switching_mission_end_to_end():
    """A short smoke mission on a tiny archive, through the chunk runner and in process."""
    cfg = load_config("smoke", overrides={"selector": {"dwell_time": 1.0}})
    archive = crafted_archive(GENOMES)
    sc = ScenarioSet.for_level(cfg, "rubble", "low", 2)
    out = run_chunk(make_chunks(cfg, sc, rule_spec(archive), seed=0, stream=1)[0])
    assert set(EPISODE_KEYS) <= set(out)
    assert np.isfinite(out["switches_per_min"]).all() and (out["switches_per_min"] >= 0).all()
    c = SwitchingController(cfg, archive.elites(), trace=True)
    res = run_mission(_mission(cfg), c)
    analysis = switching_analysis(c.trace(), cfg.episode.dt)
    np.testing.assert_allclose(res.metrics["switches_per_min"], analysis["switches_per_min"])
    tr = c.trace()
    assert set(np.unique(tr["skill"])) <= set(range(len(ROWS)))
    # Every query answered by the rules: the skill after a query is the rule's choice.
    sel = c.selector
    q = tr["queried"]
    prev = np.vstack([np.full((1, 2), c.default), tr["skill"][:-1]])
    expected = np.array([sel.select(tr["g"][k], prev[k]) for k in range(len(q))])
    np.testing.assert_array_equal(tr["skill"][q], expected[q])
    hold = ~q & tr["active"]
    np.testing.assert_array_equal(tr["skill"][hold], prev[hold])


class Scripted:
    """A selector whose answer at its n-th call is row n of a (steps, B) table."""

    def __init__(self, table):
        self.table = np.asarray(table)
        self.calls = 0

    def reset(self, n):
        self.calls = 0

    def select(self, g, current):
        out = self.table[self.calls].copy()
        self.calls += 1
        return out


def test_episode_metrics_give_each_episodes_cooccurrence():
    """dt = 0.1 s, so the change test looks 50 steps back and the window is +-20 steps.

    ``schedule``: robot 0's v_max jumps 0.1 -> 0.9 at step 10, a change on steps 10-59
    (against the value at step 0, then against 0.9); it switches at step 5 (the change at
    10 is 5 steps away) and at 100 (the last change, 59, is 41 steps away): 1 of 2. Robot
    1's h_t is 0.8 on steps 30-39, a change there; its switch at 35 co-occurs: 1 of 1.
    Robot 2 never switches: NaN.
    """
    steps = 120
    table = np.zeros((steps, 3), dtype=np.int64)
    table[5:100, 0], table[100:, 0] = 1, 2
    table[35:, 1] = 3
    default = SwitchingController(CFG, ELITES).default
    table[:, 2] = default
    table[:5, 0] = default
    table[:35, 1] = default
    assert default not in (1, 2, 3)
    c = SwitchingController(CFG, ELITES, Scripted(table), dwell=False)
    _, clock = drive(c, steps)
    assert clock.switches.tolist() == [2, 1, 0]
    m = c.episode_metrics()
    assert m["switches"].tolist() == [2, 1, 0]
    np.testing.assert_allclose(m["switch_cooccurrence"][:2], [0.5, 1.0])
    assert np.isnan(m["switch_cooccurrence"][2])
    c.reset(Clock(3))  # a new batch starts with nothing recorded
    assert c.episode_metrics()["switches"].tolist() == [0, 0, 0]


def test_chunks_return_the_switching_figures_nan_for_a_fixed_skill():
    cfg = load_config("smoke", overrides={"selector": {"dwell_time": 0.5}})
    archive = crafted_archive(GENOMES)
    sc = ScenarioSet.for_level(cfg, "rubble", "low", 2)
    out = run_chunk(make_chunks(cfg, sc, rule_spec(archive), seed=0, stream=1)[0])
    minutes = out["steps"] * cfg.episode.dt / 60.0
    np.testing.assert_allclose(out["switches"], out["switches_per_min"] * minutes)
    has = out["switches"] > 0
    assert np.isnan(out["switch_cooccurrence"][~has]).all()
    assert ((out["switch_cooccurrence"][has] >= 0) & (out["switch_cooccurrence"][has] <= 1)).all()
    fixed = ControllerSpec(kind="skills", genomes=GENOMES[:1], rows=np.zeros(2, dtype=np.int64))
    out = run_chunk(make_chunks(cfg, sc, fixed, seed=0, stream=1)[0])
    assert np.isnan(out["switches"]).all() and np.isnan(out["switch_cooccurrence"]).all()


def test_behaviour_regions_of_descriptors():
    desc = np.array([[0.1, 0.9, 0.0], [0.1, 0.1, 0.5], [0.9, 0.5, 0.0], [0.34, 0.61, 1.0],
                     [0.35, 0.9, 0.0]])
    assert behaviour_region(desc).tolist() == [0, 1, 2, 0, 2]
    assert behaviour_region(desc[None]).shape == (1, 5)


def test_skill_trace_of_a_switching_and_of_a_fixed_controller():
    c = SwitchingController(CFG, ELITES, trace=True)
    drive(c, 12)
    got = skill_trace(c, 12, 3)
    assert set(got) == set(SKILL_TRACE_KEYS)
    tr = c.trace()
    np.testing.assert_array_equal(got["elite"], tr["skill"])
    np.testing.assert_array_equal(got["cell"], c.library.cells[tr["skill"]])
    np.testing.assert_array_equal(got["region"], behaviour_region(tr["descriptor"]))
    np.testing.assert_array_equal(got["rule"], tr["fired_rule"])
    assert got["rule1"][:, 2].all() and not got["rule1"][:, 0].any()
    # a controller that keeps no skill trace: every entry is "absent"
    fixed = skill_trace(object(), 4, 2)
    assert (fixed["elite"] == -1).all() and fixed["cell"].shape == (4, 2, 3)
    assert (fixed["rule"] == -1).all() and np.isnan(fixed["descriptor"]).all()
    assert not fixed["switched"].any() and not fixed["rule1"].any()
    # the runner asks the controller (its method), and fills the absent form otherwise
    mine = c.skill_trace(12, 3)
    assert all(np.array_equal(mine[k], got[k], equal_nan=True) for k in SKILL_TRACE_KEYS)
    blank = no_skill_trace(4, 2)
    assert all(np.array_equal(blank[k], fixed[k], equal_nan=True) for k in SKILL_TRACE_KEYS)


def test_a_recorded_chunk_carries_the_running_skill():
    cfg = load_config("smoke", overrides={"selector": {"dwell_time": 0.5}})
    archive = crafted_archive(GENOMES)
    sc = ScenarioSet.for_level(cfg, "rubble", "low", 2)
    out = run_chunk(make_chunks(cfg, sc, rule_spec(archive), seed=0, stream=1,
                                record=True)[0])
    tr = out["trace"]
    n_t = len(tr["t"])
    assert tr["elite"].shape == (n_t, 2) and tr["cell"].shape == (n_t, 2, 3)
    cells = np.array([e.cell for e in archive.elites()])
    np.testing.assert_array_equal(tr["cell"], cells[tr["elite"]])
    assert set(np.unique(tr["rule"])) <= {1, 2, 3, 4, 5, 6}
    assert tr["confirmed"].shape == (n_t, 2) and tr["confirmed"].dtype == bool
    np.testing.assert_array_equal(tr["rule1"], tr["g"][:, :, 4] >= cfg.selector.h_crit)
    # the switches of the trace are those the episode metrics count
    np.testing.assert_array_equal(tr["switched"].sum(axis=0), out["switches"])


def test_a_stuck_robot_switches_to_the_next_usable_elite_by_q():
    """Stuck recovery: a robot whose position estimate stays within stuck_radius for
    recovery_time s takes the usable elites in order of Q (never the one it runs), whatever
    the dwell time; a moving robot, and a robot under Rule 1, never does."""
    assert CFG.selector.recovery_time == 0.0  # an option, off by default
    on = dataclasses.replace(CFG, selector=dataclasses.replace(CFG.selector,
                                                               recovery_time=10.0))
    c = SwitchingController(on, ELITES)
    order = c.recovery_order
    q = c.library.quality[order]
    assert len(order) >= 2 and np.all(np.diff(q) <= 0)
    assert c.library.usable(CFG.selector)[order].all()
    quiet = lambda k: np.stack([g_state(), g_state(), g_state(hazard=0.9)])  # noqa: E731
    steps = int(round(25.0 / DT))
    skills, clock = drive(c, steps, speed=np.array([0.0, 0.3, 0.0]), g=quiet)
    t10, t20 = int(round(10.0 / DT)), int(round(20.0 / DT))
    first = order[0] if order[0] != skills[0, 0] else order[1]
    assert (skills[:t10, 0] == skills[0, 0]).all() and skills[t10, 0] == first
    # Ten seconds later, still stuck: the next one, although the dwell time has not passed.
    assert skills[t20, 0] != first and skills[t20, 0] in order
    assert c.recoveries.tolist() == [2, 0, 0]
    assert (skills[:, 1] == skills[0, 1]).all()  # moving: Rule 6 default throughout
    assert (skills[:, 2] == skills[0, 2]).all()  # Rule 1 holds: no recovery
    off = SwitchingController(CFG, ELITES)
    skills, _ = drive(off, steps, speed=0.0, g=quiet)
    assert (skills[:, 0] == skills[0, 0]).all() and off.recoveries.tolist() == [0, 0, 0]
