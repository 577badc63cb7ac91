"""Per-episode descriptors (Sec. 5.2.1, App. A.1) and the episode accumulator."""

from __future__ import annotations

import numpy as np
import pytest

from ucmesl_cli.config import load_config
from ucmesl_cli.mission.metrics import (
    EpisodeAccumulator,
    descriptor_ranges,
    normalize,
    risk_exposure,
    tortuosity,
    uncertainty_preference,
)
from ucmesl_cli.mission.quality import quality

CFG = load_config("smoke")
EPS = CFG.descriptor.epsilon
NU = CFG.descriptor.nu


def _run(positions: np.ndarray, omega: np.ndarray, cfg=None, **series: np.ndarray) -> dict:
    """Feed one trajectory (positions[0] is the start) through a 1-episode accumulator."""
    t = len(omega)
    acc = EpisodeAccumulator.from_config(1, CFG if cfg is None else cfg, start=positions[:1])
    get = {k: np.asarray(v, dtype=float) for k, v in series.items()}
    for i in range(t):
        acc.add(c_haz=get.get("c_haz", np.zeros(t))[i:i + 1],
                h_local=get.get("h_local", np.zeros(t))[i:i + 1],
                pos=positions[i + 1:i + 2], v=get.get("v", np.zeros(t))[i:i + 1],
                omega=omega[i:i + 1],
                min_clearance=get.get("clearance", np.full(t, 5.0))[i:i + 1],
                collided=get.get("collided", np.zeros(t, bool))[i:i + 1].astype(bool),
                active=np.ones(1, bool))
    return acc.finish([np.array([])], np.zeros(1))


def test_straight_line_kappa_is_about_one_plus_nu_var():
    n = 200
    positions = np.stack([np.linspace(0.0, 10.0, n + 1), np.full(n + 1, 2.0)], axis=1)
    omega = np.where(np.arange(n) % 2 == 0, 0.2, -0.2)  # Var = 0.04 exactly
    kappa = tortuosity(positions, omega, EPS, NU)
    assert kappa == pytest.approx(10.0 / (10.0 + EPS) + NU * 0.04, rel=1e-12)
    assert abs(kappa - (1.0 + NU * 0.04)) < EPS / 10.0 + 1e-12
    out = _run(positions, omega)
    assert out["kappa"][0] == pytest.approx(kappa, rel=1e-12)


def test_square_loop_has_near_zero_displacement_and_large_kappa():
    side, per_side = 2.0, 50
    corners = np.array([[0, 0], [side, 0], [side, side], [0, side], [0, 0]], dtype=float)
    pts = [corners[0]]
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        for s in np.linspace(0, 1, per_side + 1)[1:]:
            pts.append(a + s * (b - a))
    positions = np.array(pts)
    omega = np.zeros(len(positions) - 1)
    omega[per_side - 1::per_side] = 1.0  # one turn at each corner
    kappa = tortuosity(positions, omega, EPS, NU)
    assert kappa == pytest.approx(4 * side / EPS + NU * np.var(omega), rel=1e-9)
    out = _run(positions, omega)
    assert out["kappa"][0] == pytest.approx(kappa, rel=1e-9)
    assert out["kappa_norm"][0] == 1.0  # far above the pilot p99: clipped (Eq. A3)


@pytest.mark.parametrize("theta", [0.3, 0.8, 1.2])
def test_zig_zag_kappa_is_one_over_cos(theta):
    n_seg, seg = 40, 0.5
    steps = np.array([[np.cos(theta), np.sin(theta) * (1 if i % 2 == 0 else -1)]
                      for i in range(n_seg)]) * seg
    positions = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    omega = np.zeros(n_seg)
    length = n_seg * seg
    disp = np.linalg.norm(positions[-1])
    assert disp == pytest.approx(length * np.cos(theta), abs=seg)
    expected = length / (disp + EPS)
    assert tortuosity(positions, omega, EPS, NU) == pytest.approx(expected, rel=1e-12)
    assert _run(positions, omega)["kappa"][0] == pytest.approx(expected, rel=1e-12)


def test_zig_zag_is_more_tortuous_than_straight_and_less_than_loop():
    straight = np.stack([np.linspace(0, 5, 21), np.zeros(21)], axis=1)
    zz = np.stack([np.linspace(0, 5, 21), np.where(np.arange(21) % 2, 0.5, 0.0)], axis=1)
    loop = np.stack([np.cos(np.linspace(0, 2 * np.pi, 21)), np.sin(np.linspace(0, 2 * np.pi, 21))],
                    axis=1)
    w = np.zeros(20)
    k = [tortuosity(p, w, EPS, NU) for p in (straight, zz, loop)]
    assert k[0] < k[1] < k[2]


def test_means_of_hazard_and_entropy():
    c = np.array([0.0, 0.5, 1.0, 0.5])
    h = np.array([0.9, 0.1])
    assert risk_exposure(c) == pytest.approx(0.5)
    assert uncertainty_preference(h) == pytest.approx(0.5)
    np.testing.assert_allclose(risk_exposure(np.stack([c, 2 * c / 2])), [0.5, 0.5])
    with pytest.raises(ValueError):
        risk_exposure(np.zeros(0))


def test_near_miss_counts_one_per_run_of_at_least_n_near():
    # Re-armed at d_near itself, after n_near steps out of the zone; episode scored as run.
    cfg = load_config("smoke", overrides={"quality": {"near_miss_rearm": 0.0,
                                                      "score_horizon": False}})
    d = cfg.safety.d_near
    assert cfg.safety.n_near == 3
    lo, hi = d - 0.05, d + 0.05
    clearance = np.array([hi, lo, lo, lo, lo, hi, hi, hi,  # run of 4 -> 1, then 3 out
                          lo, lo, hi,              # run of 2 -> 0
                          lo, lo, lo, hi, hi, hi,  # run of 3 -> 1
                          np.nan, lo, lo, hi,      # NaN breaks the run: 0
                          d, d, d, d])             # exactly d_near is not "< d_near": 0
    t = len(clearance)
    positions = np.zeros((t + 1, 2))
    out = _run(positions, np.zeros(t), cfg, clearance=clearance)
    assert out["near_misses"][0] == 2
    assert out["S_collision"][0] == pytest.approx(cfg.quality.near_miss_beta * 2)


def test_one_encounter_is_one_near_miss_however_noise_crosses_d_near():
    # A robot beside a wall whose range flickers across d_near: one event until it has
    # been back beyond near_miss_rearm for n_near steps, then a second encounter counts.
    cfg = load_config("smoke", overrides={"quality": {"score_horizon": False}})
    d, rearm = cfg.safety.d_near, cfg.quality.near_miss_rearm
    assert rearm > d + 0.1
    lo, mid, far = d - 0.05, d + 0.05, rearm + 0.05
    flicker = [lo, lo, lo, mid, lo, lo, lo, mid, mid, lo, lo, lo, lo]
    clearance = np.array(flicker + [far, far, lo, lo, lo]    # out for 2 steps: same event
                         + [far, far, far] + [lo, lo, lo])   # out for 3: a second one
    t = len(clearance)
    out = _run(np.zeros((t + 1, 2)), np.zeros(t), cfg, clearance=clearance)
    assert out["near_misses"][0] == 2


def test_an_episode_ended_early_is_charged_its_events_over_the_horizon():
    cfg = load_config("smoke")
    horizon = cfg.steps_per_episode
    d = cfg.safety.d_near
    t = horizon // 4
    clearance = np.full(t, 5.0)
    clearance[2:5] = d - 0.05  # one near miss in a quarter of the horizon
    early = _run(np.zeros((t + 1, 2)), np.zeros(t), cfg, clearance=clearance)
    assert early["near_misses"][0] == 1
    assert early["S_collision"][0] == pytest.approx(cfg.quality.near_miss_beta * horizon / t)
    # the same steps run to the horizon (nothing more happens) pay the count once
    full_clear = np.concatenate([clearance, np.full(horizon - t, 5.0)])
    full = _run(np.zeros((horizon + 1, 2)), np.zeros(horizon), cfg, clearance=full_clear)
    assert full["S_collision"][0] == pytest.approx(cfg.quality.near_miss_beta)
    # stopping early never pays: the early episode's Q is below the full one's
    assert early["Q"][0] < full["Q"][0]


def test_accumulator_matches_reference_with_ragged_episodes():
    rng = np.random.default_rng(7)
    n, t = 4, 60
    ends = np.array([60, 37, 1, 15])  # active steps per episode
    start = rng.uniform(0, 5, size=(n, 2))
    pos = start[:, None, :] + np.cumsum(rng.normal(0, 0.05, size=(n, t, 2)), axis=1)
    v = rng.uniform(-0.5, 0.5, size=(n, t))
    w = rng.uniform(-1, 1, size=(n, t))
    c = rng.uniform(0, 1, size=(n, t))
    h = rng.uniform(0, 1, size=(n, t))
    clr = rng.uniform(0.1, 0.4, size=(n, t))
    col = rng.uniform(size=(n, t)) < 0.1
    acc = EpisodeAccumulator.from_config(n, CFG, start=start)
    for i in range(t):
        active = i < ends
        # after an episode ends the engine may hand over anything; it must be ignored
        junk = np.where(active, 1.0, 1e6)
        acc.add(c[:, i] * junk, h[:, i] * junk, pos[:, i] * junk[:, None], v[:, i] * junk,
                w[:, i] * junk, clr[:, i], col[:, i], active)
    times = [np.array([30.0, 12.0]), np.array([]), np.array([5.0]), np.array([])]
    cov = np.array([0.5, 0.2, 0.0, 0.9])
    out = acc.finish(times, cov)
    lam = CFG.quality.energy_lambda
    for e in range(n):
        k = ends[e]
        traj = np.vstack([start[e], pos[e, :k]])
        assert out["steps"][e] == k
        assert out["rho"][e] == pytest.approx(c[e, :k].mean())
        steps = np.linalg.norm(np.diff(traj, axis=0), axis=1)
        # eta over the path (descriptor.eta_mean = "path"): H_N weighted by distance moved
        assert out["eta"][e] == pytest.approx((h[e, :k] * steps).sum() / steps.sum())
        assert out["kappa"][e] == pytest.approx(tortuosity(traj, w[e, :k], EPS, NU), rel=1e-9)
        assert out["S_energy"][e] == pytest.approx(np.mean(np.abs(v[e, :k]) + lam * np.abs(w[e, :k])))
        assert out["collisions"][e] == col[e, :k].sum()
    np.testing.assert_array_equal(out["victims"], [2, 0, 1, 0])
    assert out["ttfv"][0] == 12.0 and out["ttfv"][2] == 5.0
    assert np.isnan(out["ttfv"][1]) and np.isnan(out["ttfv"][3])
    b = normalize(np.stack([out["rho"], out["eta"], out["kappa"]], 1),
                  descriptor_ranges(CFG.descriptor))
    np.testing.assert_allclose(out["rho_norm"], b[:, 0])
    q = quality(out["S_victim"], cov, out["rho_norm"], out["S_energy"], out["S_collision"],
                CFG.quality.weights)
    np.testing.assert_allclose(out["Q"], q)


def test_eta_over_time_is_the_printed_mean_and_a_still_robot_has_eta_zero_over_the_path():
    t = 20
    h = np.linspace(0.2, 0.9, t)
    still = np.zeros((t + 1, 2))
    path_still = _run(still, np.zeros(t), h_local=h)
    assert path_still["eta"][0] == 0.0
    timed = load_config("smoke", overrides={"descriptor": {"eta_mean": "time"}})
    assert _run(still, np.zeros(t), timed, h_local=h)["eta"][0] == pytest.approx(h.mean())
    # a robot that moves only in the second half is judged by where it moved
    moving = np.zeros((t + 1, 2))
    moving[t // 2 + 1:, 0] = np.arange(1, t - t // 2 + 1) * 0.05
    out = _run(moving, np.zeros(t), h_local=h)
    assert out["eta"][0] == pytest.approx(h[t // 2:].mean())


def test_accumulator_without_start_uses_first_position():
    acc = EpisodeAccumulator.from_config(1, CFG)
    for x in (1.0, 2.0, 3.0):
        acc.add(np.zeros(1), np.zeros(1), np.array([[x, 0.0]]), np.zeros(1), np.zeros(1),
                np.full(1, 5.0), np.zeros(1, bool), np.ones(1, bool))
    out = acc.finish([np.array([])], np.zeros(1))
    assert out["kappa"][0] == pytest.approx(2.0 / (2.0 + EPS))


def test_normalize_clips_to_unit_interval():
    ranges = np.array([[0.0, 1.0], [0.5, 1.5], [1.0, 9.0]])
    raw = np.array([[-1.0, 0.5, 5.0], [0.25, 2.0, 1.0], [2.0, 1.0, 9.0]])
    np.testing.assert_allclose(normalize(raw, ranges),
                               [[0.0, 0.0, 0.5], [0.25, 1.0, 0.0], [1.0, 0.5, 1.0]])
    with pytest.raises(ValueError, match="p99 > p1"):
        normalize(raw, np.array([[0.0, 1.0], [1.0, 1.0], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="shape"):
        normalize(raw[:, :2], ranges)


def _reference_add(acc, c_haz, h_local, pos, v, omega, min_clearance, collided, active):
    """The accumulator step as array code (the definition the compiled step must equal)."""
    a = active
    fresh = a & np.isnan(acc.start[:, 0])
    acc.start[fresh] = pos[fresh]
    acc.last_pos[fresh] = pos[fresh]
    acc.steps[a] += 1
    acc.sum_c_haz[a] += c_haz[a]
    acc.sum_h_local[a] += h_local[a]
    acc.sum_energy[a] += np.abs(v[a]) + acc.energy_lambda * np.abs(omega[a])
    ds = np.linalg.norm(pos[a] - acc.last_pos[a], axis=1)
    acc.path_length[a] += ds
    acc.sum_h_path[a] += h_local[a] * ds
    acc.last_pos[a] = pos[a]
    k = acc.steps[a]
    delta = omega[a] - acc.omega_mean[a]
    acc.omega_mean[a] += delta / k
    acc.omega_m2[a] += delta * (omega[a] - acc.omega_mean[a])
    acc.collisions[a] += collided[a]
    # armed rows (near_run >= 0) count consecutive steps in the near zone; an event disarms
    # them until n_near consecutive steps at or beyond d_rearm (or with no return)
    armed = a & (acc.near_run >= 0)
    run = np.where(min_clearance < acc.d_near, acc.near_run + 1, 0)
    hit = armed & (run == acc.n_near)
    acc.near_misses[hit] += 1
    acc.near_run[armed] = np.where(hit[armed], -1, run[armed])
    acc.clear_run[hit] = 0
    disarmed = a & ~armed
    out = np.where(np.isnan(min_clearance) | (min_clearance >= acc.d_rearm),
                   acc.clear_run + 1, 0)
    back = disarmed & (out >= acc.n_near)
    acc.near_run[back] = 0
    acc.clear_run[back] = 0
    stay = disarmed & ~back
    acc.clear_run[stay] = out[stay]


@pytest.mark.parametrize("n", [1, 32])
def test_accumulator_step_equals_its_array_definition_bit_for_bit(n):
    cfg = load_config("lab")
    rng = np.random.default_rng(n)
    start = None if n == 1 else rng.uniform(0, 20, (n, 2))
    got = EpisodeAccumulator.from_config(n, cfg, start=start)
    want = EpisodeAccumulator.from_config(n, cfg, start=start)
    pos = rng.uniform(0, 20, (n, 2))
    for step in range(200):
        pos = pos + rng.normal(0, 0.05, (n, 2)) * (rng.random((n, 1)) < 0.8)
        clearance = rng.choice([0.1, 0.3, 1.0, np.nan], n)
        series = (rng.random(n), rng.random(n), pos, rng.uniform(0, 0.5, n),
                  rng.choice([-1.0, 0.0, 0.3, rng.normal()], n), clearance,
                  rng.random(n) < 0.05, rng.random(n) < (0.0 if step == 7 else 0.8))
        got.add(*series)
        _reference_add(want, *series)
    for name, value in vars(want).items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(getattr(got, name), value, err_msg=name)
    assert want.near_misses.sum() > 0 and want.collisions.sum() > 0
