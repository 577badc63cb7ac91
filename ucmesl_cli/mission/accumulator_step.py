"""The compiled step of :meth:`ucmesl_cli.mission.metrics.EpisodeAccumulator.add`.

Kept apart from :mod:`ucmesl_cli.mission.metrics` so that reading an archive (which imports
the descriptors, as the CLI's help does) loads no numba.
"""

from __future__ import annotations

import numpy as np

from ucmesl_cli._jit import njit


@njit(cache=True)
def accumulate_step(c_haz, h_local, pos, v, omega, min_clearance, collided, active,
                    energy_lambda, d_near, n_near, d_rearm, steps, sum_c_haz, sum_h_local,
                    sum_h_path, sum_energy, path_length, start, last_pos, omega_mean, omega_m2, collisions,
                    near_misses, near_run, clear_run):  # pragma: no cover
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
        ds = np.sqrt(dx * dx + dy * dy)
        path_length[b] += ds
        # eta over the path: the local entropy of the places the robot moves through
        sum_h_path[b] += h_local[b] * ds
        last_pos[b, 0] = pos[b, 0]
        last_pos[b, 1] = pos[b, 1]
        # Welford's update keeps Var(omega) exact without storing the sequence.
        delta = omega[b] - omega_mean[b]
        omega_mean[b] += delta / np.float64(steps[b])
        omega_m2[b] += delta * (omega[b] - omega_mean[b])
        collisions[b] += collided[b]
        # A near miss is one entry into the near zone: n_near consecutive steps below d_near
        # (Sec. 5.2.2, A.3). The next one counts only after the robot has left the zone,
        # n_near consecutive steps at or beyond d_rearm (or with no return): an encounter
        # with one obstacle is one event, however often noise moves the range across d_near.
        # near_run < 0 marks an encounter in progress.
        c = min_clearance[b]
        if near_run[b] >= 0:
            run = near_run[b] + 1 if c < d_near else 0
            if run == n_near:
                near_misses[b] += 1
                near_run[b] = -1
                clear_run[b] = 0
            else:
                near_run[b] = run
        else:
            out = clear_run[b] + 1 if (np.isnan(c) or c >= d_rearm) else 0
            if out >= n_near:
                near_run[b] = 0
                clear_run[b] = 0
            else:
                clear_run[b] = out
