"""SLAM cost and a bit-for-bit digest under a driving controller (frontier-PID).

Runs a batch of frontier-PID missions of each family (full pipeline: simulator, SLAM, maps,
o_t/g_t, safety layer) and reports, per family, the SLAM time per keyframe and per robot-step
split as in ``PoseGraphSlam.timing``, and SHA-256 digests of the estimated pose and covariance
of every step and of g_t's H_global of every step. Run it on two versions of the code and
compare the digests: equal digests mean equal bits.

    PYTHONPATH=. python benchmarks/slam_drive.py --batch 4 --steps 600 --json out.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time

import numpy as np

from ucmesl_cli.baselines.frontier_pid import FrontierPID
from ucmesl_cli.config import load_config
from ucmesl_cli.layout import G_INDEX
from ucmesl_cli.mission.mission import Mission
from ucmesl_cli.sim.batch import Sensing
from ucmesl_cli.sim.generate import generate_world


def _update(h, *arrays: np.ndarray) -> None:
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())


def drive(family: str, batch: int, steps: int, seed: int, level: str) -> dict:
    """One batch of ``batch`` frontier-PID episodes of ``family``; digests and SLAM timing."""
    cfg = load_config("quick")
    worlds = [generate_world(family, seed * 100_003 + i, cfg) for i in range(batch)]
    mission = Mission(cfg, worlds, Sensing.for_level(cfg, worlds, level), seed=seed)
    ctrl = FrontierPID(cfg, batch)
    obs, g = mission.reset()
    ctrl.reset(mission)
    slam = mission.belief.slam
    h_pose, h_global = hashlib.sha256(), hashlib.sha256()
    robot_steps = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        live = ~mission.done
        robot_steps += int(live.sum())
        obs, g, done, _ = mission.step(ctrl.act(obs, g, mission))
        _update(h_pose, slam.est_pose, slam.cov)
        _update(h_global, g[:, G_INDEX["h_global"]])
        if done.all():
            break
    wall = time.perf_counter() - t0
    keyframes = int((slam.kf_count - 1).sum())
    t = dict(slam.timing)
    slam_s = sum(v for k, v in t.items() if k != "visibility")
    return {
        "poses": h_pose.hexdigest(), "h_global": h_global.hexdigest(),
        "robot_steps": robot_steps, "keyframes": keyframes,
        "optimisations": int(slam.optimisations.sum()),
        "loop_closures": int(slam.loop_closures.sum()),
        "wall_s": wall,
        "slam_us_per_robot_step": 1e6 * slam_s / robot_steps,
        "keyframe_us_per_keyframe": 1e6 * t["keyframe"] / max(keyframes, 1),
        "update_us_per_optimisation": 1e6 * t["update"] / max(int(slam.optimisations.sum()), 1),
        "marginal_us_per_optimisation": 1e6 * t["marginals"] / max(
            int(slam.optimisations.sum()), 1),
        "dead_reckon_us_per_robot_step": 1e6 * t["dead_reckon"] / robot_steps,
        "timing_s": t,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--level", default="low")
    p.add_argument("--families", default="rubble,flood,urban")
    p.add_argument("--json", default=None, help="Also write the result here.")
    args = p.parse_args()
    drive("rubble", 2, 40, args.seed + 1, args.level)  # compiles the kernels, untimed
    out = {fam: drive(fam, args.batch, args.steps, args.seed, args.level)
           for fam in args.families.split(",")}
    text = json.dumps(out, indent=1, sort_keys=True)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
