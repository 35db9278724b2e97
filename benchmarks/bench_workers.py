"""Rollouts on every core (issue 12): the simulation gate's wall time on 1 worker against 2
(target: 2 workers <= 0.6x of 1 on this 2-core machine), and through Ray when it is installed.

Setup as ``bench_gates.py`` (cached under --data): 12 scripted Lift episodes -> release ->
processor -> a ``--stage`` checkpoint trained a few steps, so its rollouts mostly run to the
horizon (many steps per episode). Each repeat runs ``SimulationGate.run`` on the same N
held-out seeds with a candidate and a baseline arm (the same checkpoint) once per setting,
interleaved (1 worker, 2 workers[, ray]) so machine load hits every side alike, and checks
that every setting produced the same result bits (the gate's metrics, details and paired
values, canonical JSON). Reported: per setting the median wall time, and the median of the
per-repeat ratios against 1 worker. Ray's first call starts a local cluster; that start is
timed apart and not in the ratio (an existing cluster is started once, not per gate).

    python benchmarks/bench_workers.py [--episodes 16] [--repeats 3] [--ray] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_gates import setup  # noqa: E402


def run_gate(inputs, episodes: int, parallel) -> tuple[float, str]:
    from ilgate.gates import GATES
    from ilgate.gates.base import GateConfig, RunContext
    from ilgate.gates.runner import held_out_seeds
    from ilgate.hashing import canonical

    opts = GATES["simulation"].Options(episodes=episodes)
    cfg = GateConfig(name="simulation", owner="coverage/model", options=opts)
    seeds = held_out_seeds(inputs.release, opts.seed, episodes)
    with tempfile.TemporaryDirectory() as scratch:
        ctx = RunContext(workspace=inputs.workspace, candidate=inputs.candidate, baseline=inputs.candidate,
                         release=inputs.release, release_path=inputs.release_path, processor=inputs.processor,
                         config=cfg, seeds=seeds, episodes=episodes,
                         artifacts_dir=Path(scratch) / "artifacts/simulation", report_dir=Path(scratch),
                         parallel=parallel)
        t0 = time.perf_counter()
        out = GATES["simulation"].run(ctx)
        wall = time.perf_counter() - t0
    return wall, json.dumps(canonical(out.result.model_dump(mode="json")), sort_keys=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stage", default="chunked", choices=["bc", "chunked"])
    ap.add_argument("--episodes", type=int, default=16, help="rollouts per arm (two arms)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ray", action="store_true", help="also run through a local Ray cluster")
    ap.add_argument("--data", type=Path, default=Path("bench-data/gates"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from ilgate.gates.runner import load_inputs
    from ilgate.parallel import Parallel, available_cores

    ws, checkpoint = setup(args.data, args.stage)
    inputs = load_inputs(ws, checkpoint)
    settings = {"workers_1": Parallel(workers=1), "workers_2": Parallel(workers=2)}
    ray_start_s = None
    if args.ray:
        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        ray_start_s = time.perf_counter() - t0
        settings["ray"] = Parallel(workers=2, executor="ray")
        run_gate(inputs, 2, settings["ray"])  # Ray workers import torch/robosuite once; not timed
    walls: dict[str, list[float]] = {k: [] for k in settings}
    bits: dict[str, set[str]] = {k: set() for k in settings}
    for _ in range(args.repeats):
        for name, parallel in settings.items():
            wall, result = run_gate(inputs, args.episodes, parallel)
            walls[name].append(wall)
            bits[name].add(result)
    identical = len(set().union(*bits.values())) == 1
    out = {
        "stage": args.stage,
        "episodes_per_arm": args.episodes,
        "repeats": args.repeats,
        "cores": available_cores(),
        "identical_results": identical,
        "wall_s": {k: statistics.median(v) for k, v in walls.items()},
        "ratio_vs_1_worker": {
            k: statistics.median(w / one for w, one in zip(v, walls["workers_1"], strict=True))
            for k, v in walls.items()
            if k != "workers_1"
        },
        "ray_cluster_start_s": ray_start_s,
        "target": "workers_2 <= 0.6 x workers_1",
    }
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    if not identical:
        sys.exit("results differ between settings")


if __name__ == "__main__":
    main()
