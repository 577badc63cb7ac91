"""Digest of everything the per-step pipeline produces, to check that a speed-up changes no bit.

Steps B robots of each family under the random pilot policy with the full onboard estimation
(as ``ucmesl bench sim --full``) and hashes, per step, o_t, g_t, the estimated and true poses,
and at the end the maps. Run it before and after a change and compare the two outputs:

    python benchmarks/step_digest.py > before.json   # on the old code
    python benchmarks/step_digest.py > after.json    # on the new code
    diff before.json after.json
"""

from __future__ import annotations

import argparse
import hashlib
import json

import numpy as np

from ucmesl_cli.config import load_config
from ucmesl_cli.estimation.onboard import OnboardEstimator, episode_specs
from ucmesl_cli.experiments.bench import _no_early_termination, _random_actions, make_sim


def _update(h, *arrays: np.ndarray) -> None:
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())


def digest(family: str, batch: int, steps: int, seed: int, level: str,
           preset: str = "quick") -> dict[str, str]:
    cfg = _no_early_termination(load_config(preset))
    sim = make_sim(cfg, family, batch, level=level, seed=seed)
    robot = OnboardEstimator(cfg, episode_specs(cfg, sim.worlds, sim.sensing), sim.angles,
                             seed=seed)
    rng = np.random.default_rng(seed)
    active = np.ones(batch, dtype=bool)
    h_feat, h_pose = hashlib.sha256(), hashlib.sha256()
    frame = sim.reset()
    for _ in range(steps):
        obs, g = robot.features(frame)
        _update(h_feat, obs, g)
        frame = sim.step(_random_actions(rng, batch, cfg))
        robot.update(frame, active)
        _update(h_pose, robot.est_pose, frame.true_pose)
    h_maps = hashlib.sha256()
    _update(h_maps, robot.occ.logodds, robot.sem.counts, robot.victims.v, robot.hazmap.thermal,
            robot.hazmap.gas, robot.hazmap.water)
    return {"features": h_feat.hexdigest(), "poses": h_pose.hexdigest(),
            "maps": h_maps.hexdigest(), "confirmed": str(len(robot.confirmed))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--steps", type=int, default=120)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--levels", default="low,high")
    p.add_argument("--preset", default="quick")
    args = p.parse_args()
    out = {f"{fam}/{lvl}": digest(fam, args.batch, args.steps, args.seed, lvl, args.preset)
           for fam in ("rubble", "flood", "urban") for lvl in args.levels.split(",")}
    print(json.dumps(out, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
