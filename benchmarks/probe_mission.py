"""Probe what the simulated mission scores for the reference controllers.

Runs each reference controller (``ucmesl_cli.mission.reference``) over N worlds per family at
the chosen degradation levels, all families in one batch, and prints one row per
(controller, level, family) with the per-episode means of the probe quantities:

Still and spinning robots run with the stuck termination off, so that they see the whole
horizon.

* ``false``: false confirmations; ``found``: confirmed true victims; ``ttfv``: median TTFV;
* ``near``: near misses; ``haz_end``: fraction of episodes ended by the hazard budget;
* ``h_max``: highest h_t (g_t ``hazard``) met; ``trace`` / ``g_tr``: raw Tr(Sigma_pp) at the
  end and the mean of g_t's ``pose_trace``; ``H_g``: H_global at the end; ``v_end``: g_t
  ``victim_max`` at the end.

Usage::

    PYTHONPATH=. python benchmarks/probe_mission.py --worlds 6 --t-max 600 \
        --levels none,low,high --controllers still,spin,driver,explorer --json out.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ucmesl_cli.config import FAMILIES, load_config
from ucmesl_cli.layout import G_INDEX
from ucmesl_cli.mission.episode import run_episodes
from ucmesl_cli.mission.reference import REFERENCE_POLICIES
from ucmesl_cli.sim.batch import HAZARD, Sensing
from ucmesl_cli.sim.generate import generate_world


def probe(controller: str, level: str, worlds: list, cfg, seed: int) -> dict:
    """Run one batch; per-episode probe quantities as lists."""
    inner = REFERENCE_POLICIES[controller]()
    n = len(worlds)
    h_max = np.zeros(n)
    g_sum = np.zeros(n)
    g_cnt = np.zeros(n)
    last = {"g": np.zeros((n, len(G_INDEX)))}

    def policy(obs, g, frame):
        live = ~frame.done
        h_max[:] = np.maximum(h_max, np.where(live, g[:, G_INDEX["hazard"]], 0.0))
        g_sum[:] += np.where(live, g[:, G_INDEX["pose_trace"]], 0.0)
        g_cnt[:] += live
        last["g"][live] = g[live]
        return inner(obs, g, frame)

    t0 = time.perf_counter()
    # The probes measure the world and the maps, so the safety layer stays out of the way.
    res = run_episodes(cfg, worlds, Sensing.for_level(cfg, worlds, level), policy, seed=seed,
                       record=True, safety=False)
    m = res.metrics
    robot = res.robot
    return {
        "controller": controller, "level": level, "family": [w.family for w in worlds],
        "false": m["false_confirmations"].tolist(), "found": m["victims"].tolist(),
        "n_victims": [w.n_victims for w in worlds], "ttfv": m["ttfv"].tolist(),
        "near": m["near_misses"].tolist(), "collisions": m["collisions"].tolist(),
        "haz_end": (m["termination"] == HAZARD).astype(float).tolist(),
        "termination": m["termination"].tolist(), "steps": m["steps"].tolist(),
        "h_max": h_max.tolist(), "g_tr": (g_sum / np.maximum(g_cnt, 1)).tolist(),
        "trace": robot.slam.trace_pp().tolist(),
        "H_g": last["g"][:, G_INDEX["h_global"]].tolist(),
        "v_end": last["g"][:, G_INDEX["victim_max"]].tolist(),
        "coverage": m["S_coverage"].tolist(), "seconds": time.perf_counter() - t0,
    }


def summarise(rows: list[dict]) -> list[str]:
    """One text line per (controller, level, family)."""
    keys = ("false", "found", "near", "haz_end", "h_max", "trace", "g_tr", "H_g", "v_end",
            "coverage")
    out = ["controller level  family  " + " ".join(f"{k:>8}" for k in keys) + "    ttfv"]
    for r in rows:
        fam = np.array(r["family"])
        for f in FAMILIES:
            sel = fam == f
            if not sel.any():
                continue
            vals = [float(np.mean(np.array(r[k])[sel])) for k in keys]
            ttfv = np.array(r["ttfv"])[sel]
            med = float(np.nanmedian(ttfv)) if np.isfinite(ttfv).any() else float("nan")
            out.append(f"{r['controller']:<10} {r['level']:<6} {f:<7} "
                       + " ".join(f"{v:8.3f}" for v in vals) + f" {med:7.1f}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--worlds", type=int, default=6, help="worlds per family")
    ap.add_argument("--t-max", type=float, default=600.0)
    ap.add_argument("--levels", default="none,low,high")
    ap.add_argument("--controllers", default="still,spin,driver,explorer")
    ap.add_argument("--runs", default=None,
                    help="controller:level pairs, e.g. spin:none,driver:low (overrides "
                         "--controllers and --levels)")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--seed", type=int, default=2_000_000_000, help="first scenario seed")
    ap.add_argument("--json", default=None, help="write every per-episode number here")
    args = ap.parse_args()
    cfg = load_config(args.preset, overrides={"episode": {"t_max": args.t_max}})
    worlds = [generate_world(f, args.seed + i, cfg) for f in args.families.split(",")
              for i in range(args.worlds)]
    rows = []
    # A robot that stays put would end on the stuck rule after 30 s: let it run the horizon.
    parked = load_config(args.preset, overrides={"episode": {"t_max": args.t_max,
                                                             "stuck_time": args.t_max + 1}})
    if args.runs:
        runs = [tuple(r.split(":")) for r in args.runs.split(",")]
    else:
        runs = [(c, lv) for c in args.controllers.split(",") for lv in args.levels.split(",")]
    for c, level in runs:
        run_cfg = parked if c in ("still", "spin") else cfg
        rows.append(probe(c, level, worlds, run_cfg, seed=args.seed))
        print(f"# {c} {level}: {rows[-1]['seconds']:.0f} s", flush=True)
        if args.json:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump({"args": vars(args), "rows": rows}, fh)
    print("\n".join(summarise(rows)))


if __name__ == "__main__":
    main()
