"""Environment steps per second of the RL vector environments (random actions).

    PYTHONPATH=. python benchmarks/bench_envs.py --preset quick --envs 4 --steps 300

RescueNavVec: one env step is one control step of every sub-mission. SkillSelectVecEnv
(with ``--archive``): one env step is one selector decision of every slot. Runs with one
numba and torch thread, as training does; prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--archive", default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from ucmesl_cli.config import load_config
    from ucmesl_cli.parallel.threads import single_threaded

    cfg = load_config(args.preset)
    rng = np.random.default_rng(args.seed)
    single_threaded()
    if args.archive:
        from ucmesl_cli.selectors.rule import SkillLibrary
        from ucmesl_cli.selectors.skill_select import SkillSelectVecEnv, archive_ranges
        from ucmesl_cli.storage.archive_file import load_archive

        data = load_archive(args.archive)
        lib = SkillLibrary.from_elites(data.elites(), data.grid)
        env = SkillSelectVecEnv(cfg, lib, args.envs, seed=args.seed,
                                ranges=archive_ranges(data))

        def act():
            return np.array([rng.choice(np.flatnonzero(m)) for m in env.action_masks()])
    else:
        from ucmesl_cli.baselines.rescue_nav import RescueNavVec

        env = RescueNavVec(cfg, args.envs, seed=args.seed)

        def act():
            return rng.uniform(-1, 1, size=(args.envs, 2)).astype(np.float32)
    env.reset()
    t0 = time.perf_counter()
    dones = 0
    for _ in range(args.steps):
        _, _, d, _ = env.step(act())
        dones += int(d.sum())
    wall = time.perf_counter() - t0
    out = {"env": "skill-select" if args.archive else "rescue-nav", "envs": args.envs,
           "steps": args.steps, "wall_s": wall,
           "env_steps_per_s": args.steps * args.envs / wall, "episodes_ended": dones}
    if args.archive:
        out["control_steps_per_s"] = env.control_steps / wall
    print(json.dumps(out))


if __name__ == "__main__":
    main()
