"""The compiled step of :meth:`ucmesl_cli.qd.descriptors.EpisodeAccumulator.add`.

Kept apart from :mod:`ucmesl_cli.qd.descriptors` so that reading an archive (which imports
the descriptors, as the CLI's help does) loads no numba.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli._jit import njit


@njit(cache=True)
def accumulate_step(c_haz, h_local, pos, v, omega, min_clearance, collided, active,
                    energy_lambda, d_near, n_near, steps, sum_c_haz, sum_h_local, sum_energy,
                    path_length, start, last_pos, omega_mean, omega_m2, collisions,
                    near_misses, near_run):  # pragma: no cover
    """One control step of :meth:`EpisodeAccumulator.add`, row by row (same operations and
    order as the array form, so the same bits)."""
    for b in range(active.size):
        if not active[b]:
            continue
        if np.isnan(start[b, 0]):
            start[b, 0] = pos[b, 0]
            start[b, 1] = pos[b, 1]
            last_pos[b, 0] = pos[b, 0]
            last_pos[b, 1] = pos[b, 1]
        steps[b] += 1
        sum_c_haz[b] += c_haz[b]
        sum_h_local[b] += h_local[b]
        # S_energy summand |v_t| + lambda |omega_t| (Sec. 5.2.2)
        sum_energy[b] += abs(v[b]) + energy_lambda * abs(omega[b])
        dx = pos[b, 0] - last_pos[b, 0]
        dy = pos[b, 1] - last_pos[b, 1]
        path_length[b] += np.sqrt(dx * dx + dy * dy)
        last_pos[b, 0] = pos[b, 0]
        last_pos[b, 1] = pos[b, 1]
        # Welford's update keeps Var(omega) exact without storing the sequence.
        delta = omega[b] - omega_mean[b]
        omega_mean[b] += delta / np.float64(steps[b])
        omega_m2[b] += delta * (omega[b] - omega_mean[b])
        collisions[b] += collided[b]
        # A near miss is one run of >= n_near consecutive steps below d_near (Sec. 5.2.2, A.3).
        run = near_run[b] + 1 if min_clearance[b] < d_near else 0
        if run == n_near:
            near_misses[b] += 1
        near_run[b] = run
