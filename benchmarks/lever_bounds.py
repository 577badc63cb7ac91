"""How much could running a piece of the onboard estimation less often save? An upper bound.

Each *lever* is one estimation component that a real robot might run at a lower rate than the
10 Hz control loop (the hazard layers, the semantic patch of o_t, the goal planner, the
negative victim evidence, the iSAM2 updates). Here each is made to cost nothing at all (its
call returns at once and the mission keeps the last result), which bounds what any lower
rate of it could gain: a rate of 1/k saves at most (1 - 1/k) of that bound.

The workload is an evolution worker's: ``bench sim --full`` stepping (simulator, SLAM, maps,
o_t and g_t under the random pilot policy, early terminations off) on one numba thread, at
the preset's ``compute.batch``. Variants run interleaved, ``--repeats`` rounds of each, and
the medians and their ratio to the unchanged pipeline are printed, measured in this run;
``all`` skips the five at once.

    PYTHONPATH=. python benchmarks/lever_bounds.py [--preset lab] [--family rubble]
        [--steps 150] [--repeats 3] [--json]

The skipped components make the mission wrong (no hazard map, a goal that never moves): the
numbers are bounds on speed only.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections.abc import Callable

import numpy as np

LEVERS = ("hazard", "semantic_patch", "goal_plan", "negative_evidence", "slam_optimise")
"""The components a lever could run less often."""


def _skip(name: str) -> Callable[[], None]:
    """Make component ``name`` cost nothing; returns the function that restores it."""
    from ucmesl_cli.estimation import goalpath, hazard_map, onboard, semantic, slam

    saved: list[tuple[object, str, object]] = []

    def swap(owner: object, attr: str, fn: object) -> None:
        saved.append((owner, attr, getattr(owner, attr)))
        setattr(owner, attr, fn)

    if name == "hazard":
        def local_hazard(self, pos, rows=None, out=None):
            return np.zeros(self.n) if out is None else out
        swap(hazard_map.HazardMap, "update", lambda self, *a, **k: None)
        swap(hazard_map.HazardMap, "local_hazard", local_hazard)
    elif name == "semantic_patch":
        real = semantic.SemanticMap.patch

        def patch(self, poses, rows=None, out=None):
            if out is not None:
                return out
            if getattr(self, "_kept_patch", None) is None:
                self._kept_patch = real(self, poses)
            return self._kept_patch
        swap(semantic.SemanticMap, "patch", patch)
    elif name == "goal_plan":
        swap(goalpath.GoalPlanner, "plan", lambda self, *a, **k: None)
    elif name == "negative_evidence":
        swap(onboard.OnboardEstimator, "_negative_evidence", lambda self, *a, **k: None)
    elif name == "slam_optimise":
        swap(slam.PoseGraphSlam, "_optimise", lambda self, *a, **k: None)
    elif name == "all":
        restores = [_skip(lever) for lever in LEVERS]

        def restore_all() -> None:
            for restore_one in reversed(restores):
                restore_one()
        return restore_all
    else:
        raise ValueError(f"unknown lever {name!r}; choose from {', '.join(LEVERS)}")

    def restore() -> None:
        for owner, attr, fn in reversed(saved):
            setattr(owner, attr, fn)
    return restore


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="lab")
    ap.add_argument("--family", default="rubble")
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=0, help="0: the preset's compute.batch")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from ucmesl_cli.config import load_config
    from ucmesl_cli.experiments.bench import _run_sim
    from ucmesl_cli.parallel.threads import single_threaded

    single_threaded()
    cfg = load_config(args.preset)
    batch = args.batch or cfg.compute.batch
    _run_sim(cfg, args.family, batch, 60, "low", 0, "kernel", True)  # compile, warm caches
    variants = ("none",) + LEVERS + ("all",)
    rates: dict[str, list[float]] = {v: [] for v in variants}
    for rep in range(args.repeats):
        for v in variants:
            restore = _skip(v) if v != "none" else (lambda: None)
            try:
                r = _run_sim(cfg, args.family, batch, args.steps, "low", rep, "kernel", True)
            finally:
                restore()
            rates[v].append(r["robot_steps"] / r["wall"])
    base = statistics.median(rates["none"])
    out = {"benchmark": "lever-bounds", "preset": args.preset, "family": args.family,
           "batch": batch, "steps": args.steps, "repeats": args.repeats,
           "robot_steps_per_s": {v: statistics.median(x) for v, x in rates.items()},
           "runs": rates,
           "bound_speedup": {v: statistics.median(x) / base for v, x in rates.items()}}
    if args.json:
        print(json.dumps(out))
        return
    print(f"{args.preset} {args.family}, B = {batch}, one thread, medians of {args.repeats}")
    for v in variants:
        print(f"  {v:<18} {out['robot_steps_per_s'][v]:>9,.0f} robot-steps/s  "
              f"x{out['bound_speedup'][v]:.3f}")


if __name__ == "__main__":
    main()
