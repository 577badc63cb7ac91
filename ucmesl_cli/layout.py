"""Named layouts of the skill observation o_t (Sec. 5.1) and the mission state g_t (Sec. 5.4.1).

The paper states d_o = 148 but its itemised parts add to 132; ucmesl implements the itemised
parts (see ``docs/observation.md`` and ``docs/deviations.md``). Every consumer indexes by name,
so ablations blank a group (``OBS_GROUPS``) without knowing offsets.
"""

from __future__ import annotations

# (name, size) in order. Sizes follow the items of Sec. 5.1.
OBS_PARTS: tuple[tuple[str, int], ...] = (
    ("lidar_range", 36),      # 36 sectors of 5 deg over the 180 deg FOV, min range / r_max
    ("lidar_missing", 36),    # 1 where every ray of the sector dropped out
    ("odometry", 6),          # v, omega, v_{t-1}, v_{t-2}, omega_{t-1}, omega_{t-2}
    ("semantic_patch", 42),   # 6 x 7 robot-centred patch of aggregated class probabilities
    ("uncertainty", 4),       # H_local, H_global, Tr(Sigma) (normalised), H_sem_global
    ("victim", 4),            # v_max, mean local v, sin and cos of bearing to the peak
    ("resource", 2),          # battery fraction b_t, comms c_t
    ("goal", 2),              # robot-frame unit vector to the frontier / IG target
)


def _slices(parts: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    out, start = {}, 0
    for name, size in parts:
        out[name] = slice(start, start + size)
        start += size
    return out


OBS_SLICES: dict[str, slice] = _slices(OBS_PARTS)
OBS_DIM: int = sum(size for _, size in OBS_PARTS)

# Indices inside the "uncertainty" block.
UNC_H_LOCAL, UNC_H_GLOBAL, UNC_TRACE, UNC_H_SEM = range(4)

G_NAMES: tuple[str, ...] = (
    "h_local", "h_global", "h_sem_global", "pose_trace", "hazard", "victim_max", "battery",
    "comms")
G_DIM: int = len(G_NAMES)
G_INDEX: dict[str, int] = {n: i for i, n in enumerate(G_NAMES)}

# Ablation groups (Table 3): which o_t slices and g_t entries each removes.
OBS_GROUPS: dict[str, dict[str, tuple]] = {
    "semantics": {
        "obs": (("semantic_patch", None), ("victim", None)),
        "g": ("hazard", "victim_max"),
    },
    "uncertainty": {
        "obs": (("uncertainty", (UNC_H_LOCAL, UNC_H_GLOBAL, UNC_TRACE)),),
        "g": ("h_local", "h_global", "pose_trace"),
    },
}
