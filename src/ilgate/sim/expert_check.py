"""Success of each scripted operator over a range of seeds (nothing is written).

    python -m ilgate.sim.expert_check --task square --seeds 50 [--first 0] [--operator direct]
        [--controller joint_position]

Seed s runs in scene SCENES[s % 2] and calibration epoch EPOCHS[s % 3] (the epoch only changes
what is recorded, not what the expert does), so both scenes are covered.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from ilgate.sim.collect import run_episode
from ilgate.sim.controllers import CONTROLLERS, DEFAULT
from ilgate.sim.envs import make_env
from ilgate.sim.tasks import EPOCHS, SCENES, TASKS, Task


def check(task: Task, operator: str, seeds: range, verbose: bool = False, controller: str = DEFAULT) -> dict:
    scenes = tuple(SCENES)
    envs = {}
    rows = []
    t0 = time.perf_counter()
    for s in seeds:
        scene = scenes[s % len(scenes)]
        if scene not in envs:
            envs[scene] = make_env(task, s, scene=scene, controller=controller)
        env = envs[scene]
        facts = run_episode(env, task.make_expert(operator), EPOCHS[s % len(EPOCHS)], s)
        rows.append({"seed": s, "scene": scene, **facts})
        if verbose:
            print(json.dumps(rows[-1]), flush=True)
    for env in envs.values():
        env.close()
    lengths = np.array([r["frames"] for r in rows])
    return {"task": task.name, "controller": controller, "operator": operator, "episodes": len(rows),
            "successes": sum(r["success"] for r in rows),
            "failed_seeds": [r["seed"] for r in rows if not r["success"]],
            "frames_mean": float(lengths.mean()), "frames_min": int(lengths.min()),
            "frames_max": int(lengths.max()), "wall_s": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True, choices=sorted(TASKS))
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--operator", default=None, help="one operator (default: all)")
    ap.add_argument("--controller", default=DEFAULT, choices=sorted(CONTROLLERS))
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    task = TASKS[args.task]
    ops = [args.operator] if args.operator else list(task.operators)
    for op in ops:
        print(json.dumps(check(task, op, range(args.first, args.first + args.seeds), args.verbose,
                               args.controller)),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
