"""One DAgger round's wall time, split into rollout, labelling, write, freeze, training and gates.

    python benchmarks/bench_dagger.py [--task square] [--demos 20] [--episodes 5] [--steps 500]
                                      [--stage chunked] [--gate-episodes 5] [--out DIR]

Setup (timed apart, not part of the round): collect ``--demos`` scripted episodes (wall time and
scripted success reported: the collection rate under the observation contract, to extrapolate a
full-size collection), freeze, freeze a processor, train ``--stage`` for ``--steps``. Then one
``ilgate.dagger`` round of ``--episodes`` rollouts, whose record splits its time:

  rollout    the policy through the chunk executor in robosuite, less the expert's time
  labelling  the scripted expert asked at every visited state (and its re-plans)
  write      the aggregated LeRobotDataset: every parent frame again plus the round's
  freeze     the child release and its processor
  train      retraining from scratch with the same stage and budget
  gates      the gate file's gates, new checkpoint against the previous one

The ratio printed beside it is the rollout's ticks per second against raw stepping of the same
environment (SimEnv, zero actions) in the same process: what the executor, the policy and the
bound cost on top of the physics. The cores are shared, so each figure is one run's.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

from ilgate.dagger import make_options, run_dagger  # noqa: E402
from ilgate.processor import freeze_processor  # noqa: E402
from ilgate.release.freeze import freeze_dataset  # noqa: E402
from ilgate.sim.collect import collect  # noqa: E402
from ilgate.sim.envs import make_env  # noqa: E402
from ilgate.train.loop import train  # noqa: E402
from ilgate.workspace import init_workspace  # noqa: E402

GATES = Path(__file__).parents[1] / "gates" / "ladder.toml"


def raw_ticks_per_s(task: str, ticks: int = 400) -> float:
    env = make_env(task, 0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(ticks):
        if env.step(np.zeros(7)).done:
            env.reset(seed=0)
    rate = ticks / (time.perf_counter() - t0)
    env.close()
    return rate


def gate_file(path: Path, episodes: int) -> Path:
    text = GATES.read_text()
    text = re.sub(r"^measure_latency = true", "measure_latency = false", text, flags=re.M)
    text = re.sub(
        r"^episodes = (\d+)", lambda m: f"episodes = {min(int(m.group(1)), episodes)}", text, flags=re.M
    )
    path.write_text(text)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="square")
    ap.add_argument("--demos", type=int, default=20)
    ap.add_argument("--episodes", type=int, default=5, help="DAgger rollouts in the round")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--stage", default="chunked")
    ap.add_argument("--gate-episodes", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="workspace folder (default: a temporary one)")
    args = ap.parse_args()
    root = args.out or Path(tempfile.mkdtemp(prefix="bench_dagger."))
    root.mkdir(parents=True, exist_ok=True)
    ws = init_workspace(root)

    t0 = time.perf_counter()
    collected = collect(args.task, args.demos, 0, root / "data", progress=False)
    collect_s = time.perf_counter() - t0
    release = freeze_dataset(ws, root / "data")
    proc = freeze_processor(ws, release.release_id)
    policy = {"chunk_size": 10, "n_action_steps": 5} if args.stage in ("chunked", "act") else {}
    t0 = time.perf_counter()
    ckpt = train(ws, args.stage, release.release_id, proc.processor_id,
                 {"policy": {"dim_model": 128, **policy}, "train": {"steps": args.steps, "batch_size": 64}},
                 progress=False)
    first_train_s = time.perf_counter() - t0

    out = run_dagger(
        ws,
        ckpt.checkpoint_id,
        make_options(1, args.episodes, 0.0, gate_episodes=args.gate_episodes),
        gate_file=gate_file(root / "gates.toml", args.gate_episodes),
        progress=False,
    )
    rec = out.rounds[0]
    ticks = sum(rec.frames.values())  # one frame per rollout tick
    raw = raw_ticks_per_s(args.task)
    w = rec.wall_s
    round_s = sum(w.values())
    parent_frames = sum(e.length for e in release.episodes)
    print(json.dumps({
        "task": args.task, "stage": args.stage, "steps": args.steps,
        "collect": {"episodes": args.demos, "wall_s": round(collect_s, 1), "frames": collected["frames"],
                    "frames_per_s": round(collected["frames"] / collect_s, 1),
                    "scripted_success": collected["success_rate"],
                    "extrapolated_150_episodes_min": round(collect_s / args.demos * 150 / 60, 1)},
        "first_train_s": round(first_train_s, 1),
        "round": {"episodes": args.episodes, "ticks": ticks, "parent_frames": parent_frames,
                  "frames_written": parent_frames + ticks, "wall_s": {k: round(v, 2) for k, v in w.items()},
                  "total_s": round(round_s, 1),
                  "share": {k: round(v / round_s, 3) for k, v in w.items()},
                  "decision": rec.decision, "success_rate": rec.success_rate,
                  "frames_by_source": rec.frames, "stop_signals": list(rec.signals.reasons)},
        "rollout_ticks_per_s": round(ticks / max(w["rollout"] + w["labelling"], 1e-9), 1),
        "raw_ticks_per_s": round(raw, 1),
        "ratio_rollout_vs_raw": round(raw / max(ticks / max(w["rollout"] + w["labelling"], 1e-9), 1e-9), 2),
    }, indent=1))


if __name__ == "__main__":
    main()
