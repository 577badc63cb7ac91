"""Rank fixed controllers by every score the project computes: what does Q reward?

Runs Frontier+PID and the reference controllers (``ucmesl_cli.mission.reference``) through
whole missions with the safety layer on, as a skill would run, on worlds from a probe seed
range no stage uses (``PROBE_SEED_BASE``), and prints one row per (controller, family): the
mean Q and its terms, the raw and normalised descriptors, victims, coverage, near misses,
collisions and how the episodes ended. ``--json`` writes the per-episode rows.

Usage::

    PYTHONPATH=. python benchmarks/rank_controllers.py --worlds 5 --t-max 600 --level low
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import ucmesl_cli.baselines  # noqa: F401  (registers the frontier-pid kind)
from ucmesl_cli.config import FAMILIES, load_config
from ucmesl_cli.mission.controllers import ControllerSpec, build_controller
from ucmesl_cli.mission.mission import Mission, run_mission
from ucmesl_cli.sim.batch import REASON_NAMES, Sensing
from ucmesl_cli.sim.generate import generate_world

PROBE_SEED_BASE = 3_000_000_000
"""World seeds of the probe: above the training, selector and evaluation ranges."""

CONTROLLERS = ("frontier-pid", "explorer", "driver", "spin", "still")
KEYS = ("Q", "S_victim", "S_coverage", "rho_norm", "S_energy", "S_collision", "near_misses",
        "collisions", "victims", "eta_norm", "kappa_norm", "mean_speed", "steps")


def run(name: str, cfg, worlds, level: str, seed: int, ranges) -> dict[str, np.ndarray]:
    mission = Mission(cfg, worlds, Sensing.for_level(cfg, worlds, level), seed=seed,
                      ranges=ranges)
    res = run_mission(mission, build_controller(ControllerSpec(name), cfg, len(worlds)))
    return res.metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--worlds", type=int, default=5, help="worlds per family")
    ap.add_argument("--t-max", type=float, default=600.0)
    ap.add_argument("--level", default="low")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--config", action="append", default=[],
                    help="section.key=value overrides (JSON values), repeatable")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    overrides: dict = {"episode": {"t_max": args.t_max}}
    for item in args.config:
        key, value = item.split("=", 1)
        section, field = key.split(".")
        overrides.setdefault(section, {})[field] = json.loads(value)
    cfg = load_config(args.preset, overrides=overrides)
    families = args.families.split(",")
    worlds = [generate_world(f, PROBE_SEED_BASE + i, cfg)
              for f in families for i in range(args.worlds)]
    fam = np.array([w.family for w in worlds])
    ranges = None
    rows = []
    print(f"{'controller':<13}{'family':<7}" + "".join(f"{k[:9]:>10}" for k in KEYS)
          + "  ends")
    for name in args.controllers.split(","):
        t0 = time.perf_counter()
        m = run(name, cfg, worlds, args.level, args.seed, ranges)
        for f in families:
            sel = fam == f
            ends = np.bincount(m["termination"][sel].astype(int), minlength=len(REASON_NAMES))
            ends_s = ",".join(f"{REASON_NAMES[i]}:{c}" for i, c in enumerate(ends) if c)
            print(f"{name:<13}{f:<7}" + "".join(f"{np.mean(m[k][sel]):>10.3f}" for k in KEYS)
                  + f"  {ends_s}", flush=True)
        rows.append({"controller": name, "family": fam.tolist(), "seconds":
                     time.perf_counter() - t0,
                     **{k: np.asarray(m[k]).tolist() for k in (*KEYS, "termination")}})
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "rows": rows}, fh)


if __name__ == "__main__":
    main()
