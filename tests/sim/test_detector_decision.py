"""The compiled detector decision against its array definition, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from tests.sim.test_detectors import make_world
from ucmesl_cli.config import DetectorConfig, HazardConfig
from ucmesl_cli.sim import geodesic
from ucmesl_cli.sim.detectors import THERMAL_FOV, VISUAL_FOV, VictimDetectors
from ucmesl_cli.sim.frame import (
    DET_BATCH,
    DET_BEARING,
    DET_COLUMNS,
    DET_CONFIDENCE,
    DET_MODALITY,
    DET_RANGE,
    DET_VICTIM,
    MOD_ACOUSTIC,
    MOD_CO2,
    MOD_THERMAL,
    MOD_VISUAL,
)
from ucmesl_cli.sim.world import box


def _wrap(angle):
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def reference_path_distance(self, poses, active):
    out = np.full(self.victims.shape[:2], np.inf)
    for b in np.flatnonzero(active):
        if self._paths[b] is not None:
            dist, cres = self._paths[b]
            out[b, : self.n_victims[b]] = geodesic.lookup(dist, cres, poses[b:b + 1, :2])[0]
    return out


def reference_false_positives(self, poses, los, active):
    """Distractor firings as array code."""
    c = self.cfg
    rel = self.distractors - poses[:, None, :2]
    with np.errstate(invalid="ignore"):
        dist = np.where(self._dis_valid, np.hypot(rel[..., 0], rel[..., 1]), np.inf)
        bearing = _wrap(np.arctan2(rel[..., 1], rel[..., 0]) - poses[:, None, 2])
    mod = self._dis_mod
    in_fov = np.abs(bearing) <= self._fov[mod] / 2
    reach = dist < self._reach[mod]
    p = self._fp[mod] * self.fp_scale[:, None]
    acoustic = np.clip(1.0 - dist / c.acoustic_range, 0.0, 1.0) * np.where(
        los, 1.0, c.acoustic_occluded)
    seen = np.where(mod == MOD_ACOUSTIC, acoustic, (los & in_fov & reach).astype(float))
    idx = np.flatnonzero(active)
    u = np.ones(dist.shape)
    u[idx] = self._rng.random(dist.shape[1], rows=idx)
    hit = (u < p * seen) & active[:, None] & self._dis_valid
    fb, fk = np.nonzero(hit)
    return fb, mod[fb, fk], dist[fb, fk], bearing[fb, fk]

def reference_decide(self, poses, los, active, dis_los=None):
    """The decision as array code (the definition the compiled one must equal)."""
    c, rng = self.cfg, self._rng
    v = self.victims.shape[1]
    rel = self.victims - poses[:, None, :2]
    with np.errstate(invalid="ignore"):
        dist = np.hypot(rel[..., 0], rel[..., 1])
        bearing = _wrap(np.arctan2(rel[..., 1], rel[..., 0]) - poses[:, None, 2])
        dist = np.where(self._valid, dist, np.inf)
        smoke = 0.5 * (self._smoke.lookup(np.arange(self.n), poses[:, :2])[:, None]
                       + self._smoke_victim)
        p = np.zeros((self.n, v, 3))
        p[..., MOD_THERMAL] = c.thermal_tp * (
            los & self._thermal_ok & (np.abs(bearing) <= THERMAL_FOV / 2)
            & (dist < c.thermal_range))
        p[..., MOD_ACOUSTIC] = (c.acoustic_tp * self._acoustic_sig
                                * np.clip(1.0 - dist / c.acoustic_range, 0.0, 1.0)
                                * np.where(los, 1.0, c.acoustic_occluded))
        p[..., MOD_VISUAL] = (c.visual_tp * np.clip(1.0 - self.smoke_loss * smoke, 0.0, 1.0)
                              * (los & (np.abs(bearing) <= VISUAL_FOV / 2)
                                 & (dist < c.visual_range)))
        path = reference_path_distance(self, poses, active)
        conc = self._co2_sig * np.exp(-(path ** 2) / (2.0 * c.co2_diffusion ** 2))
    # Every deciding episode draws from its own stream only (its result does not
    # depend on the batch): v * 3 detection coins, one gas normal.
    idx = np.flatnonzero(active)
    u = np.ones((self.n, v, 3))
    u[idx] = rng.random(v * 3, rows=idx).reshape(idx.size, v, 3)
    hit = (u < p) & active[:, None, None]
    tb, tv, tm = np.nonzero(hit)
    gas_noise = np.zeros(self.n)
    gas_noise[idx] = rng.standard_normal(None, rows=idx)
    reading = conc.sum(axis=1) + c.gas_noise * gas_noise
    co2_b = np.flatnonzero((reading > c.co2_threshold) & active & (self.n_victims > 0))
    co2_v = np.argmax(conc[co2_b], axis=1) if v else np.zeros(0, dtype=np.int64)
    if dis_los is None:
        dis_los = np.zeros(self.distractors.shape[:2], dtype=bool)
    fb, fm, f_range, f_bearing = reference_false_positives(self, poses, dis_los, active)
    n_true, n_fp = tb.size + co2_b.size, fb.size
    rows = np.empty((n_true + n_fp, DET_COLUMNS))
    rows[:, DET_BATCH] = np.concatenate([tb, co2_b, fb])
    rows[:, DET_MODALITY] = np.concatenate([tm, np.full(co2_b.size, MOD_CO2), fm])
    rows[:, DET_VICTIM] = np.concatenate([tv, co2_v, np.full(n_fp, -1)])
    rows[:, DET_RANGE] = np.concatenate([dist[tb, tv], dist[co2_b, co2_v], f_range])
    rows[:, DET_BEARING] = np.concatenate([bearing[tb, tv], bearing[co2_b, co2_v],
                                           f_bearing])
    z = rng.normal_items(rows[:, DET_BATCH].astype(np.int64), 2, among=idx)
    # True and false detections get the same measurement noise.
    rows[:, DET_RANGE] = np.maximum(rows[:, DET_RANGE] * (1.0 + c.range_noise_frac * z[:, 0]),
                                    0.0)
    rows[:, DET_BEARING] = _wrap(rows[:, DET_BEARING] + c.bearing_noise * z[:, 1])
    rows[:, DET_CONFIDENCE] = self.confidence(rows[:, DET_MODALITY], rows[:, DET_RANGE])
    order = np.lexsort((rows[:, DET_MODALITY], rows[:, DET_BATCH]))
    return rows[order]


def reference_detect(self, poses, t, los, active, rows=None):
    """VictimDetectors.detect as array code: the due test, then the decision."""
    due = np.asarray(t, dtype=np.float64) + 1e-6 >= self._next
    if rows is not None:
        due = due & np.asarray(rows, dtype=bool)
    if not due.any():
        return np.zeros((0, DET_COLUMNS))
    clock = np.broadcast_to(np.asarray(t, dtype=np.float64), (self.n,))
    self._next[due] = clock[due] + self.period
    v = self.victims.shape[1]
    los = np.asarray(los, dtype=bool)
    if los.shape == (self.n, v):
        los = np.concatenate([los, np.zeros((self.n, self.distractors.shape[1]), bool)], axis=1)
    return reference_decide(self, poses, los[:, :v] & self._valid, active & due,
                            los[:, v:] & self._dis_valid)


def worlds(rng, n, max_victims=5):
    wall = box(9.9, 0.0, 10.1, 12.0)
    out = []
    for b in range(n):
        v, k = int(rng.integers(0, max_victims)), int(rng.integers(0, 6))
        victims = rng.uniform(1, 19, (v, 2))
        distractors = np.column_stack([rng.uniform(1, 19, (k, 2)), rng.integers(0, 4, k)])
        out.append(make_world(victims=victims, signature=rng.uniform(0.2, 1.5, (v, 3)),
                              smoke=rng.choice([0.0, 0.4]), distractors=distractors,
                              inner=[wall] if b % 2 else ()))
    return out


@pytest.mark.parametrize(("n", "max_victims"), [(1, 5), (12, 5), (7, 12), (5, 1)])
def test_the_decision_equals_its_array_definition_bit_for_bit(n, max_victims):
    rng = np.random.default_rng(n)
    ws = worlds(rng, n, max_victims)
    # A range noise this large makes some measured ranges negative (clipped to 0) and, for
    # a robot on a victim, -0.0 (np.maximum gives 0.0).
    cfg = DetectorConfig(thermal_fp=0.3, acoustic_fp=0.3, visual_fp=0.3, co2_fp=0.3,
                         rate_hz=1.0, range_noise_frac=0.6)
    scale = rng.uniform(0.5, 2.0, n)
    got = VictimDetectors(ws, cfg, HazardConfig(), scale, 0.5, np.random.default_rng(7))
    want = VictimDetectors(ws, cfg, HazardConfig(), scale, 0.5, np.random.default_rng(7))
    v, k = got.victims.shape[1], got.distractors.shape[1]
    fired = zeros = 0
    clock = np.zeros(n)
    for step in range(90):
        poses = np.column_stack([rng.uniform(0, 20, (n, 2)), rng.uniform(-4, 4, n)])
        if step % 3 == 0 and v:  # robots right at a victim, facing it along an FOV edge
            poses[:, :2] = np.nan_to_num(got.victims[:, 0], nan=5.0) - [1.0, 0.0]
            poses[:, 2] = rng.choice([0.0, THERMAL_FOV / 2, -VISUAL_FOV / 2], n)
        if step % 7 == 1 and v:  # on a victim: range 0
            poses[:, :2] = np.nan_to_num(got.victims[:, 0], nan=5.0)
        # Per-episode clocks, some episodes not due, some not sensed; or one clock for all.
        clock += rng.choice([0.0, 0.5, 1.0], n)
        t = float(clock[0]) if step % 5 == 4 else clock.copy()
        full = step % 2 == 0
        los = rng.random((n, v + k) if full else (n, v)) < 0.7
        active = rng.random(n) < 0.8
        sensed = None if step % 4 == 0 else rng.random(n) < 0.8
        a = got.detect(poses, t, los, active, rows=sensed)
        b = reference_detect(want, poses, t, los, active, rows=sensed)
        assert a.shape[1] == DET_COLUMNS and a.flags.c_contiguous
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(np.signbit(a), np.signbit(b))
        np.testing.assert_array_equal(got._next, want._next)
        np.testing.assert_array_equal(got._rng.state, want._rng.state)
        fired += len(a)
        zeros += int(np.count_nonzero(a[:, DET_RANGE] == 0.0))
    # max_victims 1: no victim at all (V = 0), false positives only.
    assert fired > (20 if max_victims > 1 else 0) and zeros >= (max_victims > 1)


def test_the_compiled_wrap_is_numpys_floored_modulo():
    from ucmesl_cli.sim.detectors import _wrap_one

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-20, 20, 2000), rng.normal(0, 1e6, 200),
                        np.array([np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 0.0, -0.0, 2 * np.pi,
                                  np.nextafter(np.pi, 4), np.nextafter(-np.pi, -4), np.inf,
                                  np.nan])])
    with np.errstate(invalid="ignore"):
        want = _wrap(x)
    got = np.array([_wrap_one(float(a)) for a in x])
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(want))
