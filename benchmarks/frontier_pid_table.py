"""Frontier+PID on the evaluation scenarios, beside the paper's Table 1 row (Sec. 7.4).

Runs the ``frontier-pid`` controller on ``--seeds`` evaluation scenarios per family at the
``--level`` degradation level (paper preset, T_max 600 s unless ``--t-max``), through the
same chunked runner as every evaluation (``make_chunks`` / ``run_chunks``, process
executor), and prints mean +- std of each metric with the paper's values. TTFV is averaged
over the episodes that confirmed a victim; the share that confirmed none is printed too.

Run: ``python benchmarks/frontier_pid_table.py [--seeds 30] [--workers 2] [--batch 10]``
(``--json out.json`` also writes the per-episode arrays). ``--cost 32`` instead times the
controller alone on one batch of 32 episodes per family (ms per control step of the whole
batch, beside the mission's own step time), over ``--cost-steps`` steps.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import ucmesl_cli.baselines  # noqa: F401  (registers the frontier-pid kind)
from ucmesl_cli import seeds
from ucmesl_cli.config import FAMILIES, load_config
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.mission.runner import ScenarioSet, concat, make_chunks, run_chunks
from ucmesl_cli.parallel.executors import make_executor

PAPER = {  # Table 1, Frontier+PID: (mean, std)
    "rubble": {"victims": (1.77, 0.61), "ttfv": (198.7, 44.2), "hazard": (0.091, 0.028),
               "coverage": (0.754, 0.082), "collisions": (0.28, 0.52)},
    "flood": {"victims": (1.55, 0.63), "ttfv": (228.4, 48.7), "hazard": (0.083, 0.026),
              "coverage": (0.701, 0.084), "collisions": (0.31, 0.56)},
    "urban": {"victims": (1.69, 0.65), "ttfv": (211.3, 47.5), "hazard": (0.097, 0.030),
              "coverage": (0.738, 0.087), "collisions": (0.35, 0.59)},
}
METRICS = ("victims", "ttfv", "hazard", "coverage", "collisions", "false_confirmations",
           "near_misses", "safety_overrides", "emergency_stop")
TERMINATIONS = ("running", "time_up", "collisions", "stuck", "hazard_budget", "battery")


def summarise(m: dict[str, np.ndarray]) -> dict[str, tuple[float, float]]:
    """Mean and std of each metric (TTFV over the episodes that confirmed a victim)."""
    out = {}
    for k in METRICS:
        v = np.asarray(m[k], dtype=np.float64)
        if k == "ttfv":
            v = v[np.isfinite(v)]
        out[k] = (float(v.mean()), float(v.std())) if len(v) else (float("nan"), float("nan"))
    out["no_victim"] = (float((~np.isfinite(m["ttfv"])).mean()), 0.0)
    return out


def controller_cost(cfg, n: int, steps: int, level: str) -> None:
    """Time ``act`` and ``Mission.step`` on one batch of ``n`` episodes per family."""
    from ucmesl_cli.baselines.frontier_pid import FrontierPID
    from ucmesl_cli.mission.mission import Mission
    from ucmesl_cli.sim.generate import generate_world

    for fam in FAMILIES:
        sc = ScenarioSet.for_level(cfg, fam, level, n)
        worlds = [generate_world(fam, s, cfg) for s in sc.seeds]
        mission = Mission(cfg, worlds, sc.sensing, seed=0)
        ctrl = FrontierPID(cfg, n)
        obs, g = mission.reset()
        ctrl.reset(mission)
        t_act = t_step = 0.0
        for _ in range(steps):
            t0 = time.perf_counter()
            action = ctrl.act(obs, g, mission)
            t1 = time.perf_counter()
            obs, g, _, _ = mission.step(action)
            t_act += t1 - t0
            t_step += time.perf_counter() - t1
        print(f"{fam}: B={n}, {steps} steps: controller {t_act / steps * 1e3:.2f} ms/step "
              f"(planning {ctrl.plan_time / steps * 1e3:.2f}, {ctrl.plans / steps:.1f} "
              f"replans/step), mission step {t_step / steps * 1e3:.2f} ms/step")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30, help="evaluation scenarios per family")
    ap.add_argument("--level", default="low", help="degradation level (Sec. 7.2)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch", type=int, default=10, help="episodes per chunk")
    ap.add_argument("--t-max", type=float, default=None, help="episode length in s")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--json", default=None, help="write per-episode metrics here")
    ap.add_argument("--cost", type=int, default=0, help="time the controller at this B")
    ap.add_argument("--cost-steps", type=int, default=600)
    args = ap.parse_args()
    over: dict = {"compute": {"batch": args.batch}}
    if args.t_max is not None:
        over["episode"] = {"t_max": args.t_max}
    cfg = load_config("paper", overrides=over)
    if args.cost:
        controller_cost(cfg, args.cost, args.cost_steps, args.level)
        return
    families = args.families.split(",")
    chunks, owner = [], []
    for fam in families:
        sc = ScenarioSet.for_level(cfg, fam, args.level, args.seeds)
        part = make_chunks(cfg, sc, ControllerSpec("frontier-pid"), seed=cfg.seed,
                           stream=seeds.EVALUATION)
        chunks += part
        owner += [fam] * len(part)
    t0 = time.perf_counter()
    with make_executor("process", args.workers) as executor:
        results = run_chunks(executor, chunks,
                             progress=lambda n: print(f"  {n} episodes done, "
                                                      f"{time.perf_counter() - t0:.0f} s",
                                                      flush=True))
    wall = time.perf_counter() - t0
    steps = sum(r["robot_steps"] for r in results)
    print(f"\n{len(chunks)} chunks, {steps} robot-steps in {wall:.0f} s "
          f"({wall / max(steps, 1) * 1e3 * args.workers:.2f} ms per robot-step per worker)")
    dump = {}
    print(f"\nFrontier+PID, {args.level} degradation, T_max {cfg.episode.t_max:.0f} s, "
          f"{args.seeds} seeds per family (ours: mean +- std | paper)")
    for fam in families:
        m = concat([r for r, f in zip(results, owner, strict=True) if f == fam])
        dump[fam] = {k: np.asarray(v).tolist() for k, v in m.items()}
        s = summarise(m)
        print(f"\n[{fam}]")
        for k in METRICS:
            paper = PAPER[fam].get(k)
            ref = f"{paper[0]:.3g} +- {paper[1]:.3g}" if paper else "-"
            print(f"  {k:20s} {s[k][0]:8.3f} +- {s[k][1]:7.3f}   | {ref}")
        print(f"  {'no victim found':20s} {s['no_victim'][0]:8.2f}")
        ends = np.bincount(m["termination"].astype(int), minlength=len(TERMINATIONS))
        print("  terminations        " + ", ".join(f"{n} {c}" for n, c in
                                                  zip(TERMINATIONS, ends, strict=True) if c))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(dump, fh)


if __name__ == "__main__":
    main()
