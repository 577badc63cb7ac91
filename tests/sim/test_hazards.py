"""Hazard fields: profiles, plume diffusion, composite bounds, batch vs reference."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import HazardConfig
from ucmesl_cli.sim.hazards import HAZARD_COMPONENTS, UNSTABLE_EDGE, HazardField, PackedGrids
from ucmesl_cli.sim.world import World, box


def make_world(size=(20.0, 20.0), heat=None, unstable=None, plumes=None, water=None,
               res=0.25) -> World:
    """A walled empty arena with the given hazard tables (each (k, 4)) and water grid."""
    w, h = size
    walls = [box(0, 0, w, 0.1), box(0, h - 0.1, w, h), box(0, 0, 0.1, h), box(w - 0.1, 0, w, h)]
    ny, nx = int(round(h / res)), int(round(w / res))
    return World(
        family="rubble", seed=0, size=size, obstacles=walls,
        obstacle_kind=np.zeros(4, dtype=int), obstacle_reflective=np.zeros(4, dtype=bool),
        start_pose=np.array([1.0, 1.0, 0.0]), victims=np.zeros((0, 2)),
        victim_signature=np.zeros((0, 3)), rooms=np.zeros((0, 4)), doorways=np.zeros((0, 4)),
        heat_pockets=np.zeros((0, 4)) if heat is None else np.asarray(heat, float),
        unstable_zones=np.zeros((0, 4)) if unstable is None else np.asarray(unstable, float),
        plumes=np.zeros((0, 4)) if plumes is None else np.asarray(plumes, float),
        water_res=res, water_depth=np.zeros((ny, nx)) if water is None else water)


def reference_components(world: World, cfg: HazardConfig, p: np.ndarray, t: float) -> dict:
    """Slow, obvious per-point implementation of the four components."""
    def noisy_or(values):
        keep = 1.0
        for v in values:
            keep *= 1.0 - min(max(v, 0.0), 1.0)
        return 1.0 - keep

    heat = [i * np.exp(-((p[0] - x) ** 2 + (p[1] - y) ** 2) / (2 * r * r))
            for x, y, r, i in world.heat_pockets]
    gas = []
    for x, y, peak, t_rel in world.plumes:
        if t >= t_rel:
            var = cfg.gas_radius0 ** 2 + 2 * cfg.gas_diffusion * (t - t_rel)
            d2 = (p[0] - x) ** 2 + (p[1] - y) ** 2
            gas.append(peak * cfg.gas_radius0 ** 2 / var * np.exp(-d2 / (2 * var)))
    unstable = []
    for x, y, r, i in world.unstable_zones:
        s = np.clip((r + UNSTABLE_EDGE - np.hypot(p[0] - x, p[1] - y)) / UNSTABLE_EDGE, 0, 1)
        unstable.append(i * s * s * (3 - 2 * s))
    depth = world.grid_value(world.water_depth, p[None, :])[0]
    water = min(depth / cfg.water_hazard_depth, 1.0) * cfg.water_hazard_weight
    return {"heat": noisy_or(heat), "gas": noisy_or(gas), "water": water,
            "unstable": noisy_or(unstable)}


@pytest.fixture
def cfg() -> HazardConfig:
    return HazardConfig()


def test_heat_pocket_is_gaussian(cfg):
    field = HazardField.from_worlds([make_world(heat=[[10, 10, 2.0, 0.7]])], cfg)
    pts = np.array([[10, 10], [12, 10], [10, 6], [19, 19]], dtype=float)
    heat = field.components_at(0, pts, 0.0)["heat"]
    np.testing.assert_allclose(heat[:3], 0.7 * np.exp(-np.array([0, 4, 16]) / 8.0))
    assert heat[3] < 1e-4


def test_plume_absent_before_release(cfg):
    field = HazardField.from_worlds([make_world(plumes=[[10, 10, 0.8, 30.0]])], cfg)
    pts = np.array([[10.0, 10.0], [11.0, 10.0]])
    assert np.all(field.components_at(0, pts, 29.9)["gas"] == 0.0)
    np.testing.assert_allclose(field.components_at(0, pts[:1], 30.0)["gas"], 0.8)


def test_plume_spreads_peak_falls_and_mass_is_conserved(cfg):
    world = make_world(size=(80.0, 80.0), plumes=[[40, 40, 0.8, 5.0]])
    field = HazardField.from_worlds([world], cfg)
    step = 0.25
    xs = np.arange(step / 2, 80, step)
    gx, gy = np.meshgrid(xs, xs)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    peaks, masses, widths = [], [], []
    for t in (5.0, 100.0, 400.0, 1000.0):
        gas = field.components_at(0, pts, t)["gas"]
        peaks.append(gas.max())
        masses.append(gas.sum() * step * step)
        widths.append(np.count_nonzero(gas > 0.01))
    assert np.all(np.diff(peaks) < 0)
    assert np.all(np.diff(widths) > 0)
    np.testing.assert_allclose(masses, masses[0], rtol=0.02)


def test_unstable_zone_full_inside_smooth_edge(cfg):
    field = HazardField.from_worlds([make_world(unstable=[[10, 10, 1.5, 0.7]])], cfg)
    d = np.linspace(0, 1.5 + UNSTABLE_EDGE + 1.0, 200)
    h = field.components_at(0, np.stack([10 + d, np.full_like(d, 10)], axis=1), 0.0)["unstable"]
    np.testing.assert_allclose(h[d <= 1.5], 0.7)
    assert np.all(h[d >= 1.5 + UNSTABLE_EDGE] == 0.0)
    edge = (d > 1.5) & (d < 1.5 + UNSTABLE_EDGE)
    assert np.all((h[edge] > 0) & (h[edge] < 0.7))
    assert np.all(np.diff(h) <= 1e-12)
    assert np.max(np.abs(np.diff(h))) < 0.7 / 3  # no jump at the rim


def test_water_component_scales_depth(cfg):
    depth = np.zeros((80, 80))
    depth[:, 40:] = 0.15
    depth[:, 60:] = 0.6  # deeper than water_hazard_depth saturates
    field = HazardField.from_worlds([make_world(water=depth)], cfg)
    pts = np.array([[5.0, 5.0], [12.0, 5.0], [17.0, 5.0]])
    water = field.components_at(0, pts, 0.0)["water"]
    expected = np.minimum(np.array([0.0, 0.15, 0.6]) / cfg.water_hazard_depth, 1.0)
    np.testing.assert_allclose(water, expected * cfg.water_hazard_weight)
    np.testing.assert_allclose(field.water_depth(pts[1:2]), [0.15])


def test_cost_always_in_unit_interval_and_at_least_each_component(cfg):
    rng = np.random.default_rng(1)
    worlds = []
    for _ in range(6):
        k = rng.integers(0, 5)
        worlds.append(make_world(
            heat=np.c_[rng.uniform(0, 20, (k, 2)), rng.uniform(0.5, 3, k), rng.uniform(0, 1, k)],
            unstable=[[rng.uniform(0, 20), rng.uniform(0, 20), 2.0, 1.0]],
            plumes=np.c_[rng.uniform(0, 20, (3, 2)), np.ones(3), rng.uniform(0, 50, 3)],
            water=rng.uniform(0, 0.5, (80, 80))))
    field = HazardField.from_worlds(worlds, cfg)
    for t in (0.0, 25.0, 300.0):
        for _ in range(20):
            pos = rng.uniform(-2, 22, (6, 2))
            cost = field.cost(pos, t)
            comps = field.components(pos, t)
            assert np.all((cost >= 0) & (cost <= 1))
            for name in HAZARD_COMPONENTS:
                assert np.all((comps[name] >= 0) & (comps[name] <= 1))
                assert np.all(cost >= comps[name] - 1e-12)


def test_lone_source_cost_equals_its_value(cfg):
    field = HazardField.from_worlds([make_world(heat=[[5, 5, 1.0, 0.9]])], cfg)
    np.testing.assert_allclose(field.cost_at(0, np.array([[5.0, 5.0]]), 0.0), [0.9])


def test_batch_matches_reference_with_padding(cfg):
    rng = np.random.default_rng(2)
    worlds = [
        make_world(),
        make_world(heat=[[3, 4, 1.2, 0.6], [5, 5, 2.0, 0.8]], plumes=[[10, 10, 0.9, 2.0]]),
        make_world(unstable=[[8, 8, 1.0, 0.7]], water=rng.uniform(0, 0.3, (80, 80))),
    ]
    field = HazardField.from_worlds(worlds, cfg)
    for t in (0.0, 10.0, 120.0):
        pos = rng.uniform(0, 20, (3, 2))
        batch = field.components(pos, t)
        cost = field.cost(pos, t)
        for b, world in enumerate(worlds):
            ref = reference_components(world, cfg, pos[b], t)
            single = field.components_at(b, pos[b:b + 1], t)
            for name in HAZARD_COMPONENTS:
                np.testing.assert_allclose(batch[name][b], ref[name], atol=1e-12)
                np.testing.assert_allclose(single[name][0], ref[name], atol=1e-12)
            np.testing.assert_allclose(cost[b], 1 - np.prod([1 - v for v in ref.values()]))
    assert field.cost(pos, 500.0)[0] == 0.0  # the padded episode has no sources


def test_evaluate_local_matches_world_points(cfg):
    field = HazardField.from_worlds([make_world(heat=[[6, 5, 2.0, 0.8]]),
                                     make_world(plumes=[[4, 6, 0.9, 0.0]])], cfg)
    poses = np.array([[5.0, 5.0, 0.3], [4.0, 4.0, -2.0]])
    local = np.array([[1.0, 0.0], [2.0, 1.0], [0.0, 0.0]])
    out = field.evaluate_local(poses, local, 50.0)
    for b in range(2):
        c, s = np.cos(poses[b, 2]), np.sin(poses[b, 2])
        world = poses[b, :2] + local @ np.array([[c, s], [-s, c]])
        ref = field.evaluate(np.full(3, b), world, 50.0)
        np.testing.assert_allclose(out[b], ref)


def test_bad_shapes_raise(cfg):
    field = HazardField.from_worlds([make_world(), make_world()], cfg)
    with pytest.raises(ValueError, match="shape"):
        field.cost(np.zeros((3, 2)), 0.0)
    with pytest.raises(ValueError, match="episode indices"):
        field.evaluate(np.array([2]), np.zeros((1, 2)), 0.0)
    with pytest.raises(ValueError, match="radii"):
        HazardField.from_worlds([make_world(heat=[[1, 1, 0.0, 0.5]])], cfg)


def test_harm_leaves_out_water_but_keeps_heat(cfg):
    depth = np.full((80, 80), 0.3)
    world = make_world(water=depth, heat=[[15.0, 15.0, 2.0, 0.8]])
    field = HazardField.from_worlds([world, world], cfg)
    pos = np.array([[5.0, 5.0], [15.0, 15.0]])  # water only; water and the pocket's centre
    cost, harm = field.cost_and_harm(pos, 0.0)
    np.testing.assert_allclose(cost, field.cost(pos, 0.0))
    assert cost[0] == pytest.approx(cfg.water_hazard_weight) and harm[0] < 1e-9
    assert harm[1] == pytest.approx(0.8)


@pytest.mark.parametrize("n", [1, 32])
def test_cost_and_harm_are_the_composites_of_the_components_bit_for_bit(cfg, n):
    rng = np.random.default_rng(n)
    worlds = []
    for b in range(n):
        k = int(rng.integers(0, 4))
        worlds.append(make_world(
            heat=np.column_stack([rng.uniform(0, 20, (k, 2)), rng.uniform(0.5, 3, k),
                                  rng.uniform(0.2, 1.0, k)]),
            unstable=[[10, 10, 2.0, 0.6]] if b % 2 else None,
            plumes=[[rng.uniform(0, 20), rng.uniform(0, 20), 0.9, 5.0]] if b % 3 else None,
            water=rng.choice([0.0, 0.1, 0.6], (80, 80))))
    field = HazardField.from_worlds(worlds, cfg)
    for t in (0.0, np.linspace(0.0, 300.0, n)):
        pos = rng.uniform(-1, 21, (n, 2))
        pos[0] = worlds[0].heat_pockets[0, :2] if len(worlds[0].heat_pockets) else pos[0]
        comp = field.evaluate(np.arange(n), pos, t)[:, :4]
        cost, harm = field.cost_and_harm(pos, t)
        np.testing.assert_array_equal(cost, 1.0 - np.prod(1.0 - np.clip(comp, 0, 1), axis=-1))
        np.testing.assert_array_equal(
            harm, 1.0 - np.prod(1.0 - np.clip(comp[:, [0, 1, 3]], 0, 1), axis=-1))


def test_evaluate_local_is_evaluate_at_the_rotated_points_bit_for_bit(cfg):
    import math

    rng = np.random.default_rng(3)
    worlds = [make_world(heat=[[6, 5, 2.0, 0.8], [3, 3, 1.0, 0.5]], plumes=[[4, 6, 0.9, 0.0]],
                         unstable=[[5, 5, 1.5, 0.6]], water=rng.uniform(0, 0.3, (80, 80)))
              for _ in range(5)]
    field = HazardField.from_worlds(worlds, cfg)
    poses = np.column_stack([rng.uniform(2, 8, (5, 2)), rng.uniform(-4, 4, 5)])
    local = np.vstack([rng.uniform(-3, 3, (30, 2)), [[0.0, 0.0]]])
    t = rng.uniform(0, 60, 5)
    for rows in (None, np.array([3, 0]), np.array([], dtype=np.int64)):
        got = field.evaluate_local(poses, local, t, rows=rows)
        which = range(5) if rows is None else rows.tolist()
        assert got.shape == (len(which), 31, 5)
        for i, b in enumerate(which):
            c, s = math.cos(poses[b, 2]), math.sin(poses[b, 2])
            world = np.array([[poses[b, 0] + c * x - s * y, poses[b, 1] + s * x + c * y]
                              for x, y in local])
            np.testing.assert_array_equal(got[i], field.evaluate(np.full(31, b), world, t))
    with pytest.raises(ValueError, match="rows"):
        field.evaluate_local(poses, local, t, rows=np.array([5]))


def test_sensor_readings_reject_rows_outside_the_batch(cfg):
    from ucmesl_cli.config import DetectorConfig
    from ucmesl_cli.sim.detectors import _thermal_geometry

    field = HazardField([np.zeros((0, 4))] * 2, [np.zeros((0, 4))] * 2, [np.zeros((0, 4))] * 2,
                        PackedGrids([np.zeros((4, 4))] * 2, np.full(2, 0.5)), cfg)
    angles = np.linspace(-1.0, 1.0, 9)
    local, ranges, ray = _thermal_geometry(DetectorConfig(), angles)
    out = (np.zeros((2, ranges.size, 3)), np.zeros(2), np.zeros(2))
    for rows in ([2], [-1], [0, 5]):
        with pytest.raises(ValueError, match="rows"):
            field.sensor_readings(np.zeros((2, 3)), 0.0, local, ranges, ray, np.ones((2, 9)),
                                  np.array(rows, dtype=np.int64), np.zeros(len(rows)), 0.0, out)
    np.testing.assert_array_equal(out[0], 0.0)
