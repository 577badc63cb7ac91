"""Procedural worlds: geometry, counts, reachability, determinism (Sec. 7.1, App. A.6).

Reachability and clearance are recomputed here from the polygons with matplotlib's
point-in-polygon test and a disk dilation, independently of the generator's own check.
"""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as MplPath
from scipy import ndimage

from tests.sim.helpers import walled_room
from ucmesl_cli.config import FAMILIES, ConfigError, load_config
from ucmesl_cli.sim.generate import _repair, generate_world
from ucmesl_cli.sim.world import (
    BLOCKED_DOOR,
    DEBRIS,
    DYN_DOOR,
    RUBBLE,
    WALL,
    dynamic_pose,
    transform,
)

SEEDS = range(25)
HALF_WIDTH = 0.2  # robot 0.4 m wide
REACH = 1.0


@pytest.fixture(scope="module")
def cfg():
    return load_config("paper")


@pytest.fixture(scope="module")
def worlds(cfg):
    return {f: [generate_world(f, s, cfg) for s in SEEDS] for f in FAMILIES}


def _raster(polys, shape, res):
    occ = np.zeros(shape, dtype=bool)
    for p in polys:
        x0, y0 = np.maximum(np.floor(p.min(axis=0) / res).astype(int), 0)
        x1, y1 = np.ceil(p.max(axis=0) / res).astype(int)
        x1, y1 = min(x1, shape[1]), min(y1, shape[0])
        if x1 <= x0 or y1 <= y0:
            continue
        gx, gy = np.meshgrid((np.arange(x0, x1) + 0.5) * res, (np.arange(y0, y1) + 0.5) * res)
        inside = MplPath(p).contains_points(np.column_stack([gx.ravel(), gy.ravel()]))
        occ[y0:y1, x0:x1] |= inside.reshape(gx.shape)
    return occ


def _dynamic_footprints(world):
    polys = []
    for obs in world.dynamic:
        times = (np.linspace(0.0, obs.period, 64) if obs.kind == DYN_DOOR
                 else np.linspace(obs.phase, obs.phase + obs.period, 16))
        polys += [transform(obs.vertices, dynamic_pose(obs, t)) for t in times]
    return polys


def _reachable(world, res):
    """(start cell free after inflation, per-victim reachable) from scratch."""
    w, h = world.size
    shape = (int(round(h / res)), int(round(w / res)))
    occ = _raster(world.obstacles + _dynamic_footprints(world), shape, res)
    k = int(round(HALF_WIDTH / res))
    yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
    inflated = ndimage.binary_dilation(occ, structure=xx ** 2 + yy ** 2 <= k * k)
    lab, _ = ndimage.label(~inflated)
    sx, sy = (world.start_pose[:2] / res).astype(int)
    if inflated[sy, sx]:
        return False, np.zeros(world.n_victims, dtype=bool)
    comp = lab == lab[sy, sx]
    cy, cx = np.nonzero(comp)
    centres = np.column_stack([(cx + 0.5) * res, (cy + 0.5) * res])
    ok = [np.min(np.linalg.norm(centres - v, axis=1)) <= REACH for v in world.victims]
    return True, np.array(ok)


def _distance(point, polys):
    best = np.inf
    for p in polys:
        if MplPath(p).contains_point(point):
            return 0.0
        a, b = p, np.roll(p, -1, axis=0)
        ab = b - a
        u = np.clip(((point - a) * ab).sum(1) / (ab * ab).sum(1), 0.0, 1.0)
        best = min(best, np.linalg.norm(a + u[:, None] * ab - point, axis=1).min())
    return best


def _in_box(points, boxes):
    """(N, R) bool: point inside box."""
    p = np.atleast_2d(points)[:, None, :]
    return ((p[..., 0] >= boxes[:, 0]) & (p[..., 0] <= boxes[:, 2])
            & (p[..., 1] >= boxes[:, 1]) & (p[..., 1] <= boxes[:, 3]))


def test_unknown_family_is_a_config_error(cfg):
    with pytest.raises(ConfigError, match="rubble"):
        generate_world("lava", 0, cfg)


@pytest.mark.parametrize("family", FAMILIES)
def test_polygons_convex_ccw_inside_and_closed(worlds, cfg, family):
    fam = cfg.scenarios.family(family)
    for world in worlds[family]:
        w, h = world.size
        assert (w, h) == tuple(fam.size)
        assert len(world.obstacles) == len(world.obstacle_kind) == len(world.obstacle_reflective)
        for p in world.obstacles:
            e = np.roll(p, -1, axis=0) - p
            cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
            assert (cross > 0).all(), "not strictly convex and counter-clockwise"
            assert (p >= -1e-9).all() and (p[:, 0] <= w + 1e-9).all() and (p[:, 1] <= h + 1e-9).all()
        occ = _raster(world.obstacles, (int(round(h / 0.1)), int(round(w / 0.1))), 0.1)
        assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, -1].all()


@pytest.mark.parametrize("family", FAMILIES)
def test_every_victim_reachable(worlds, family):
    for world in worlds[family]:
        start_free, ok = _reachable(world, 0.1)
        assert start_free, f"seed {world.seed}: start inside inflated obstacles"
        assert ok.all(), f"seed {world.seed}: victims {np.flatnonzero(~ok)} unreachable"


@pytest.mark.parametrize("family", FAMILIES)
def test_start_pose_clear_and_fields_consistent(worlds, cfg, family):
    for world in worlds[family]:
        w, h = world.size
        swept = _dynamic_footprints(world)
        assert _distance(world.start_pose[:2], world.obstacles + swept) >= 0.6
        assert -np.pi <= world.start_pose[2] <= np.pi
        shape = (int(round(h / world.water_res)), int(round(w / world.water_res)))
        assert world.water_depth.shape == world.terrain.shape == world.smoke.shape == shape
        assert (world.smoke >= 0).all() and (world.smoke <= 1).all()
        assert (world.terrain > 0).all() and (world.terrain <= 1).all()
        assert world.victim_signature.shape == (world.n_victims, 3)
        assert (world.victim_signature >= 0.3).all() and (world.victim_signature <= 1).all()
        res = cfg.maps.resolution
        assert world.free_res == res
        assert world.free_mask.shape == (int(round(h / res)), int(round(w / res)))
        sx, sy = (world.start_pose[:2] / res).astype(int)
        assert world.free_mask[sy, sx]
        occ = _raster(world.obstacles, world.free_mask.shape, res)
        assert not (world.free_mask & occ).any()
        assert world.free_mask.sum() > 0.3 * (~occ).sum()


@pytest.mark.parametrize("family", FAMILIES)
def test_hazard_counts_and_ranges(worlds, cfg, family):
    fam, hz = cfg.scenarios.family(family), cfg.hazards
    for world in worlds[family]:
        n_heat, n_unst, n_plume = len(world.heat_pockets), len(world.unstable_zones), len(world.plumes)
        assert fam.n_hazards[0] <= n_heat + n_unst + n_plume <= fam.n_hazards[1]
        assert fam.heat_pockets[0] <= n_heat <= fam.heat_pockets[1]
        assert fam.unstable_zones[0] <= n_unst <= fam.unstable_zones[1]
        assert fam.plume_sources[0] <= n_plume <= fam.plume_sources[1]
        if n_heat:
            r, c = world.heat_pockets[:, 2], world.heat_pockets[:, 3]
            assert ((r >= fam.heat_radius[0]) & (r <= fam.heat_radius[1])).all()
            assert ((c >= fam.heat_intensity[0]) & (c <= fam.heat_intensity[1])).all()
        if n_plume:
            peak, release = world.plumes[:, 2], world.plumes[:, 3]
            assert ((peak >= hz.gas_peak[0]) & (peak <= hz.gas_peak[1])).all()
            assert ((release >= 0) & (release <= 60)).all()
        assert fam.n_victims[0] <= world.n_victims <= fam.n_victims[1]
        assert fam.n_dynamic[0] <= len(world.dynamic) <= fam.n_dynamic[1]


def test_rubble_rooms_piles_and_distinct_victim_rooms(worlds, cfg):
    fam = cfg.scenarios.rubble
    for world in worlds["rubble"]:
        assert fam.n_rooms[0] <= len(world.rooms) <= fam.n_rooms[1]
        piles = [p for p, k in zip(world.obstacles, world.obstacle_kind, strict=True) if k == RUBBLE]
        owner = _in_box(np.array([p.mean(axis=0) for p in piles]), world.rooms).argmax(axis=1)
        per_room = np.bincount(owner, minlength=len(world.rooms))
        assert (per_room >= fam.rubble_per_room[0]).all()
        assert (per_room <= fam.rubble_per_room[1]).all()
        for p in piles:
            assert 5 <= len(p) <= 8
            diameter = np.linalg.norm(p[:, None] - p[None], axis=-1).max()
            assert 0.3 <= diameter <= 2 * 0.8 + 1e-9
        rooms_of_victims = _in_box(world.victims, world.rooms).argmax(axis=1)
        assert len(set(rooms_of_victims)) == world.n_victims


def test_rubble_blocked_doorway_fraction_near_paper(worlds, cfg):
    extra = [generate_world("rubble", s, cfg) for s in range(100, 160)]
    doors = np.vstack([w.doorways for w in worlds["rubble"] + extra])
    assert abs(doors[:, 3].mean() - cfg.scenarios.rubble.doorway_block_fraction) < 0.05
    for world in worlds["rubble"]:
        seals = [p for p, k in zip(world.obstacles, world.obstacle_kind, strict=True)
                 if k == BLOCKED_DOOR]
        assert len(seals) == int(world.doorways[:, 3].sum())
        for x, y, _, blocked in world.doorways:
            covered = any(MplPath(p).contains_point((x, y)) for p in seals)
            assert covered == bool(blocked)


@pytest.mark.parametrize("family", ["rubble", "urban"])
def test_doorways_wide_and_passable(worlds, family):
    for world in worlds[family]:
        res = 0.1
        w, h = world.size
        occ = _raster(world.obstacles, (int(round(h / res)), int(round(w / res))), res)
        free = ~ndimage.binary_dilation(occ, iterations=int(round(HALF_WIDTH / res)))
        for x, y, theta, blocked in world.doorways:
            d = np.linalg.norm(world.landmarks - [x, y], axis=1)
            jambs = world.landmarks[np.argsort(d)[:2]]
            assert np.linalg.norm(jambs[0] - jambs[1]) >= 0.9  # the gap between the jambs
            along = np.array([-np.sin(theta), np.cos(theta)])
            assert abs(np.dot(jambs[0] - jambs[1], along)) >= 0.9
            if not blocked:
                assert free[int(y / res), int(x / res)]


def test_flood_tunnels_water_and_reflectors(worlds, cfg):
    fam = cfg.scenarios.flood
    n_refl = n_border = 0
    for world in worlds["flood"]:
        main, others = world.rooms[0], world.rooms[1:]
        touching = ((others[:, 0] <= main[2]) & (others[:, 2] >= main[0])
                    & (others[:, 1] <= main[3] + 1e-9) & (others[:, 3] >= main[1] - 1e-9))
        assert fam.n_rooms[0] <= touching.sum() <= fam.n_rooms[1]
        # Victims in side tunnels, legs or alcoves, never in the main tunnel.
        inside = _in_box(world.victims, world.rooms)
        assert inside[:, 1:].any(axis=1).all() and not inside[:, 0].any()
        depth = world.water_depth
        assert depth.min() >= fam.water_depth[0] and depth.max() <= fam.water_depth[1] + 1e-12
        assert depth.max() > 0.5 * fam.water_depth[1]
        rock = _raster(world.obstacles, depth.shape, world.water_res)
        assert (depth[rock] == 0).all()
        w, h = world.size
        probes, owner = [], []
        for i, p in enumerate(world.obstacles):
            e = np.roll(p, -1, axis=0) - p
            normal = np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
            q = np.vstack([a + np.linspace(0.005, 0.995, int(np.hypot(*d) / 0.05) + 3)[:, None] * d
                           + 0.02 * n for a, d, n in zip(p, e, normal, strict=True)])
            keep = (q[:, 0] > 0) & (q[:, 0] < w) & (q[:, 1] > 0) & (q[:, 1] < h)
            probes.append(q[keep])
            owner.append(np.full(keep.sum(), i))
        probes, owner = np.vstack(probes), np.concatenate(owner)
        solid = np.zeros(len(probes), dtype=bool)
        for p in world.obstacles:
            solid |= MplPath(p).contains_points(probes)
        borders = np.isin(np.arange(len(world.obstacles)), owner[~solid])
        assert not (world.obstacle_reflective & ~borders).any()
        n_border += borders.sum()
        n_refl += world.obstacle_reflective.sum()
    assert abs(n_refl / n_border - fam.reflective_fraction) < 0.05


def test_urban_indoor_outdoor_collapse_and_dynamics(worlds, cfg):
    fam = cfg.scenarios.urban
    kinds_seen = set()
    for world in worlds["urban"]:
        assert fam.n_rooms[0] <= len(world.rooms) <= fam.n_rooms[1]
        assert not _in_box(world.start_pose[:2], world.rooms).any()
        assert (world.obstacle_kind == DEBRIS).sum() > 0
        debris = np.array([p.mean(axis=0) for p, k in zip(world.obstacles, world.obstacle_kind,
                                                          strict=True) if k == DEBRIS])
        under = world.grid_value(world.terrain, debris)
        assert np.median(under) <= 0.6 + 1e-9 < 0.85 <= np.median(world.terrain)
        assert world.terrain.std() > 0 and (world.grid_value(world.smoke, debris) > 0.1).all()
        for obs in world.dynamic:
            kinds_seen.add(obs.kind)
            if obs.kind == DYN_DOOR:
                d = np.linalg.norm(world.doorways[:, :2] - obs.anchor[:2], axis=1)
                assert d.min() <= 0.75  # hinged at a jamb of a doorway
            else:
                assert 0 <= obs.phase <= cfg.episode.t_max and obs.amplitude <= 1.5
    assert kinds_seen == {0, 1}


@pytest.mark.parametrize("family", FAMILIES)
def test_same_seed_same_world_other_seed_differs(cfg, family):
    a, b, c = (generate_world(family, s, cfg) for s in (7, 7, 8))
    for name in ("obstacle_kind", "obstacle_reflective", "start_pose", "victims",
                 "victim_signature", "rooms", "doorways", "heat_pockets", "unstable_zones",
                 "plumes", "water_depth", "terrain", "smoke", "landmarks", "free_mask"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert all(np.array_equal(p, q) for p, q in zip(a.obstacles, b.obstacles, strict=True))
    assert [o.anchor.tolist() for o in a.dynamic] == [o.anchor.tolist() for o in b.dynamic]
    assert not np.array_equal(a.start_pose, c.start_pose)
    assert len(a.obstacles) != len(c.obstacles) or not all(
        np.array_equal(p, q) for p, q in zip(a.obstacles, c.obstacles, strict=True))


def test_crowded_rooms_are_repaired_never_unreachable(monkeypatch):
    """Large piles and a single draw force the repair path; the worlds stay reachable."""
    import ucmesl_cli.sim.generate as gen
    import ucmesl_cli.sim.generate.rubble as rubble_mod

    repaired = []

    def spy(world, res, half_width):
        repaired.append(world.seed)
        return original(world, res, half_width)

    original = gen._repair
    monkeypatch.setattr(gen, "_repair", spy)
    monkeypatch.setattr(gen, "MAX_REDRAWS", 1)
    monkeypatch.setattr(rubble_mod, "RUBBLE_RADIUS", (0.8, 1.2))
    cfg = load_config("paper", overrides={"scenarios": {"rubble": {"rubble_per_room": [5, 5]}}})
    for seed in range(20):
        assert _reachable(generate_world("rubble", seed, cfg), 0.1)[1].all()
    assert repaired


def test_repair_removes_the_rubble_that_encloses_a_victim():
    ring = [transform(np.array([[-0.4, -0.3], [0.4, -0.3], [0.4, 0.3], [-0.4, 0.3]]),
                      np.array([6.0 + 1.6 * np.cos(a), 5.0 + 1.6 * np.sin(a), a + np.pi / 2]))
            for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)]
    world = walled_room(start=(2.0, 5.0, 0.0), inner=ring, victims=[[6.0, 5.0]])
    world.obstacle_kind = np.array([WALL] * 4 + [RUBBLE] * len(ring))
    assert not _reachable(world, 0.1)[1].all()
    fixed = _repair(world, 0.1, HALF_WIDTH)
    assert _reachable(fixed, 0.1)[1].all()
    assert (fixed.obstacle_kind == WALL).sum() == 4 and len(fixed.obstacles) > 4


@pytest.mark.parametrize("family", FAMILIES)
def test_distractors_on_free_cells_apart_from_victims_and_other_modalities(worlds, cfg, family):
    from ucmesl_cli.sim.generate._common import DISTRACTOR_SEPARATION, DISTRACTOR_VICTIM_GAP
    for w in worlds[family]:
        d = w.distractors
        assert d.shape[1] == 3 and len(d) >= 1
        cells = (d[:, :2] / w.free_res).astype(int)
        assert w.free_mask[cells[:, 1], cells[:, 0]].all()
        gap = np.linalg.norm(d[:, None, :2] - w.victims[None], axis=-1)
        assert gap.min() >= DISTRACTOR_VICTIM_GAP
        apart = np.linalg.norm(d[:, None, :2] - d[None, :, :2], axis=-1)
        other = d[:, None, 2] != d[None, :, 2]
        assert (apart[other] >= DISTRACTOR_SEPARATION).all()


def test_rubble_gets_water_only_when_configured(cfg):
    import dataclasses
    dry = generate_world("rubble", 3, cfg)
    wet_cfg = dataclasses.replace(cfg, scenarios=dataclasses.replace(
        cfg.scenarios, rubble=dataclasses.replace(cfg.scenarios.rubble, water_depth=(0.0, 0.3))))
    wet = generate_world("rubble", 3, wet_cfg)
    assert dry.water_depth.max() == 0.0
    assert wet.water_depth.max() == pytest.approx(0.3)
    # The layout is the same: water is drawn last.
    assert len(dry.obstacles) == len(wet.obstacles)
    np.testing.assert_array_equal(dry.victims, wet.victims)
