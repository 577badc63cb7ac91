"""LiDAR degradation (Sec. 7.1, 7.2) and the per-episode sensing parameters (Sec. 5.3, 7.2).

A noiseless scan from the ray caster is degraded ray by ray, in this order:

1. Dropout with probability p_d: no return, flagged missing (Sec. 7.2).
2. A spurious short return (dust, droplets) with probability
   ``false_return_rate * noise / 0.1``: uniform between 0 and the true range.
3. No hit within range: the scan reads max range (free space, not missing).
4. A hit on a reflective surface (flood) returns a multipath false range with probability
   ``reflective_false_rate``: uniform between the true range and max range (Sec. 7.1).
5. Otherwise the true range plus Gaussian noise sigma (Sec. 7.2).

Ranges are clipped to [0, max range]; missing rays read max range, so a consumer that
forgets the missing mask sees free space rather than a phantom obstacle at 0 m.

One numba kernel does all of it, drawing from each episode's own stream
(:class:`~ucmesl_cli.streams.RowStreams`, one call per episode and scan): ray ``r`` reads
the call's uniform ``3r``, which decides the exclusive events above (re-normalised after each
test), and a ray that keeps its true range adds the normal made of uniforms ``3r + 1`` and
``3r + 2``.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli._jit import njit
from ucmesl_cli.config import Config, LidarConfig
from ucmesl_cli.rowsel import selected_rows
from ucmesl_cli.sim.comms import default_outage_rate
from ucmesl_cli.streams import RowStreams, as_streams, call_key, element_uniform

NOISE_REFERENCE = 0.1
"""Range noise in m at which spurious returns occur at ``false_return_rate`` (LidarConfig)."""

TRAIN_FP_LEVELS = ("none", "high")
"""Sec. 5.3 "thermal FP rate perturbation": FP scale uniform between these two levels' (ours)."""


@njit(cache=True)
def _degrade_kernel(true_ranges: np.ndarray, hit_reflective: np.ndarray, max_range: np.ndarray,
                    dropout: np.ndarray, noise: np.ndarray, reflective_rate: float,
                    false_rate_per_noise: float, state: np.ndarray, rows: np.ndarray,
                    ranges: np.ndarray, missing: np.ndarray) -> None:
    n_rays = true_ranges.shape[1]
    for i in range(rows.size):
        b = rows[i]
        key = call_key(state, b)
        r_max = max_range[b]
        p_d = dropout[b]
        sigma = noise[b]
        p_s = min(max(false_rate_per_noise * sigma, 0.0), 1.0)
        for r in range(n_rays):
            u = element_uniform(key, 3 * r)
            if u < p_d:
                missing[b, r] = True
                ranges[b, r] = r_max
                continue
            missing[b, r] = False
            u = (u - p_d) / (1.0 - p_d)  # uniform again, given "not dropped"
            true = true_ranges[b, r]
            hit = true < r_max  # False for inf and NaN (no hit)
            reach = true if hit else r_max
            if u < p_s:
                ranges[b, r] = (u / p_s) * reach
                continue
            if not hit:
                ranges[b, r] = r_max
                continue
            u = (u - p_s) / (1.0 - p_s)
            if hit_reflective[b, r] and u < reflective_rate:
                value = true + (u / reflective_rate) * (r_max - true)
            else:
                u1 = 1.0 - element_uniform(key, 3 * r + 1)
                u2 = element_uniform(key, 3 * r + 2)
                value = true + sigma * np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
            ranges[b, r] = min(max(value, 0.0), r_max)


def apply_lidar_degradation(true_ranges: np.ndarray, hit_reflective: np.ndarray,
                            max_range: np.ndarray, dropout: np.ndarray, noise: np.ndarray,
                            rng: RowStreams | np.random.Generator,
                            cfg: LidarConfig, *, rows: np.ndarray | None = None,
                            out: tuple[np.ndarray, np.ndarray] | None = None,
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Degrade a batch of noiseless scans (Sec. 7.1, 7.2).

    Args:
        true_ranges: (B, R) true ranges in m; inf, NaN or >= max range means no hit.
        hit_reflective: (B, R) bool, the ray's hit is on a reflective surface.
        max_range: (B,) maximum range in m.
        dropout: (B,) per-ray dropout probability p_d in [0, 1].
        noise: (B,) range noise sigma in m.
        rng: the episodes' streams (one row each; every row degraded advances by one call).
        cfg: reflective and spurious-return rates.
        rows: degrade these episodes' scans only (default: all); the other rows of the
            result are ``out``'s and their streams do not advance.
        out: (B, R) ranges and missing flags to write into (needed with ``rows``).

    Returns:
        ranges: (B, R) measured ranges in [0, max_range] (max_range where missing).
        missing: (B, R) bool, no return.
    """
    true_ranges = np.ascontiguousarray(true_ranges, dtype=np.float64)
    if true_ranges.ndim != 2:
        raise ValueError(f"true_ranges must be (B, R), got shape {true_ranges.shape}")
    n_batch = true_ranges.shape[0]
    hit_reflective = np.ascontiguousarray(hit_reflective, dtype=np.bool_)
    per_episode = (np.ascontiguousarray(max_range, dtype=np.float64),
                   np.ascontiguousarray(dropout, dtype=np.float64),
                   np.ascontiguousarray(noise, dtype=np.float64))
    want = (n_batch,)
    if hit_reflective.shape != true_ranges.shape or per_episode[0].shape != want \
            or per_episode[1].shape != want or per_episode[2].shape != want:
        raise ValueError("hit_reflective must match true_ranges and max_range, dropout, noise "
                         f"must be ({n_batch},)")
    sel, ranges = selected_rows(n_batch, rows, None if out is None else out[0],
                                true_ranges.shape, np.float64, "apply_lidar_degradation")
    _, missing = selected_rows(n_batch, rows, None if out is None else out[1],
                               true_ranges.shape, np.bool_, "apply_lidar_degradation")
    _degrade_kernel(true_ranges, hit_reflective, *per_episode, float(cfg.reflective_false_rate),
                    float(cfg.false_return_rate / NOISE_REFERENCE),
                    as_streams(rng, n_batch).state, sel, ranges, missing)
    return ranges, missing


def sensing_params(cfg: Config, family: str, level: str) -> dict[str, float]:
    """One episode's sensing at a Sec. 7.2 degradation level in an environment family.

    Returns:
        ``dropout`` p_d, ``noise`` sigma in m (the level's, raised to the family's noise floor,
        Sec. 7.1), ``max_range`` in m (App. A.6) and ``fp_scale``, the factor on every
        detector's FP rate (Sec. 7.2 FP rate relative to the reference level).
    """
    fam = cfg.scenarios.family(family)
    row = cfg.degradation.level(level)
    return {
        "dropout": float(row.lidar_dropout),
        "noise": float(max(row.range_noise, fam.lidar_noise_floor)),
        "max_range": float(fam.lidar_max_range),
        "fp_scale": float(cfg.degradation.fp_scale(level)),
    }


def sample_training_sensing(cfg: Config, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Draw the Sec. 5.3 training randomisation for n episodes of the training family.

    With ``cfg.map_elites.randomize_sensing`` off, every episode gets the evaluation level
    (``cfg.evaluation.degradation``) and the Sec. 7.3 outage process.

    Returns:
        (n,) arrays ``dropout``, ``noise`` (raised to the family floor), ``max_range``,
        ``fp_scale`` and ``outage_rate`` lambda in 1/s (for :class:`CommsProcess`).
    """
    me = cfg.map_elites
    fam = cfg.scenarios.family(me.train_family)
    if not me.randomize_sensing:
        base = sensing_params(cfg, me.train_family, cfg.evaluation.degradation)
        out = {k: np.full(n, v) for k, v in base.items()}
        rate = cfg.comms.outage_rate
        out["outage_rate"] = np.full(n, default_outage_rate(cfg.comms) if rate is None else rate)
        return out
    fp_lo, fp_hi = (cfg.degradation.fp_scale(level) for level in TRAIN_FP_LEVELS)
    return {
        "dropout": rng.uniform(*me.train_dropout, size=n),
        "noise": np.maximum(rng.uniform(*me.train_noise, size=n), fam.lidar_noise_floor),
        "max_range": np.full(n, float(fam.lidar_max_range)),
        "fp_scale": rng.uniform(fp_lo, fp_hi, size=n),
        "outage_rate": rng.uniform(*me.train_outage_rate, size=n),
    }
