"""Training throughput: `ilgate train` against lerobot's own `lerobot-train`, same run.

Same release (lerobot-train reads a private copy of the release folder, so nothing it writes can
touch the store), same network — lerobot's ACT with dim_model 128, chunk_size 10,
n_action_steps 10 and every other field at lerobot's default (VAE on: ilgate's `act` stage) —
same batch size (16), CPU, each command in a fresh process, and the same torch thread count for
both: lerobot-train gets it through OMP_NUM_THREADS, ilgate through its `train.num_threads`
(default 1). `--threads 1,2` measures each count; the headline ratio is at ilgate's default.

Steps per second are measured by differencing: each command runs twice, for a short and a long
step count, and the rate is (long − short) / (wall_long − wall_short). Start-up (imports, reading
the data, building the model) cancels out, so the figure is the steady-state training rate of
each loop as a user runs it. ilgate's loop also scores the val split every 100 steps and saves
its resume state every 200 steps; lerobot-train does neither — both costs count against ilgate.

The two tools alternate (ilgate, lerobot, ilgate, lerobot) so that load from other processes on
a shared machine falls on both; `--repeats N` repeats the whole measurement and reports medians.

    python benchmarks/bench_train.py [--short 50] [--long 350] [--episodes 30] [--repeats 1]
                                     [--threads 1,2] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

BATCH = 16
NETWORK = {"dim_model": 128, "chunk_size": 10, "n_action_steps": 10}


def _env(threads: int) -> dict[str, str]:
    return {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "HF_DATASETS_OFFLINE": "1",
        "WANDB_MODE": "disabled",
        "TOKENIZERS_PARALLELISM": "false",
        "OMP_NUM_THREADS": str(threads),
        "MKL_NUM_THREADS": str(threads),
    }


def _timed(cmd: list[str], cwd: Path, threads: int) -> tuple[float, str]:
    start = time.perf_counter()
    out = subprocess.run(cmd, cwd=cwd, env=_env(threads), capture_output=True, text=True)
    wall = time.perf_counter() - start
    if out.returncode != 0:
        raise SystemExit(f"{cmd[0]} failed ({out.returncode}):\n{out.stderr[-3000:]}")
    return wall, out.stdout


def make_release(root: Path, episodes: int) -> tuple[str, str, Path]:
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset
    from ilgate.release.synthetic import write_ilgate_dataset
    from ilgate.workspace import init_workspace

    ws = init_workspace(root)
    lengths = [40 + (7 * i) % 21 for i in range(episodes)]  # 40-60 frames, like a short Lift episode
    release = freeze_dataset(ws, write_ilgate_dataset(root / "source", n_episodes=episodes, lengths=lengths))
    proc = freeze_processor(ws, release.release_id)
    return release.release_id, proc.processor_id, ws.release_dir(release.release_id)


def ilgate_cmd(release: str, proc: str, config: Path, steps: int, stage: str = "act",
               batch: int = BATCH) -> list[str]:
    return [sys.executable, "-m", "ilgate", "train", "--stage", stage, "--release", release,
            "--processor", proc, "--config", str(config), "--steps", str(steps), "--batch-size", str(batch),
            "--fresh", "--no-progress", "--json"]


def lerobot_cmd(dataset: Path, out: Path, steps: int, policy: str = "act", network: dict | None = None,
                batch: int = BATCH) -> list[str]:
    exe = Path(sys.executable).with_name("lerobot-train")
    network = NETWORK if network is None else network
    return [str(exe), "--dataset.repo_id=local/bench", f"--dataset.root={dataset}", f"--policy.type={policy}",
            *(f"--policy.{k}={v}" for k, v in network.items()), "--policy.push_to_hub=false",
            "--policy.device=cpu", "--wandb.enable=false", f"--steps={steps}", f"--batch_size={batch}",
            "--num_workers=0", "--env_eval_freq=0", f"--output_dir={out}"]


def arguments(doc: str, short: int, long: int, threads: str) -> argparse.ArgumentParser:
    """The options both training benchmarks take (bench_diffusion.py adds --batch)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--short", type=int, default=short)
    ap.add_argument("--long", type=int, default=long)
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--threads", default=threads, help="comma-separated torch thread counts")
    ap.add_argument("--json", action="store_true")
    return ap


def print_rates(results: list[dict]) -> None:
    for r in results:
        if "unreliable" in r:
            print(f"{r['threads']} thread(s): {r['unreliable']}")
            continue
        print(
            f"{r['threads']} thread(s): ilgate train {r['steps_per_s']['ilgate']:.2f} steps/s, lerobot-train "
            f"{r['steps_per_s']['lerobot']:.2f} steps/s, ratio {r['ratio_ilgate_over_lerobot']:.2f} (target "
            ">= 1.0)"
        )


def main() -> None:
    args = arguments(__doc__, 50, 350, "1,2").parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        tmp = Path(tmp)
        release, proc, release_dir = make_release(tmp / "ws", args.episodes)
        dataset = tmp / "lerobot_copy"
        shutil.copytree(release_dir, dataset)  # a copy: lerobot-train must not write into the store
        results = []
        for threads in [int(t) for t in args.threads.split(",")]:
            config = tmp / f"bench_{threads}.toml"
            config.write_text("[policy]\n" + "".join(f"{k} = {v}\n" for k, v in NETWORK.items())
                              + "n_heads = 8\ndim_feedforward = 3200\nn_encoder_layers = 4\n"
                              "n_vae_encoder_layers = 4\nlatent_dim = 32\n"  # lerobot's ACT defaults
                              f"[train]\nnum_threads = {threads}\n")
            results.append(measure(
                args, tmp, threads, lambda steps, cfg=config: ilgate_cmd(release, proc, cfg, steps),
                lambda steps, out: lerobot_cmd(dataset, out, steps)))
            # On stderr at once: survives a later kill.
            print(json.dumps(results[-1], sort_keys=True), file=sys.stderr, flush=True)
        frames = json.loads((release_dir / "meta" / "info.json").read_text())["total_frames"]
    result = {
        "benchmark": "train_throughput",
        "network": {**NETWORK, "other_fields": "lerobot ACT defaults (use_vae=True, dim_feedforward=3200, "
                    "n_encoder_layers=4, n_vae_encoder_layers=4, n_heads=8)"},
        "batch_size": BATCH, "frames": frames, "steps": [args.short, args.long], "cpu_count": os.cpu_count(),
        "load_average_after": os.getloadavg(), "by_threads": results,
        "ratio_ilgate_over_lerobot": results[0].get("ratio_ilgate_over_lerobot"), "target": ">= 1.0",
    }
    if args.json:
        print(json.dumps(result, indent=2, sort_keys=True))
        return
    print_rates(results)
    print(f"batch {BATCH}, {frames} frames, load average after {result['load_average_after']}")


def measure(args, tmp: Path, threads: int, ilgate: Callable[[int], list[str]],
            lerobot: Callable[[int, Path], list[str]]) -> dict:
    """Both tools' steady-state steps/s by differencing ``args.short`` and ``args.long`` steps.

    ``ilgate(steps)`` runs in the workspace at ``tmp / "ws"`` and prints its --json line;
    ``lerobot(steps, out)`` writes into a fresh ``out``. Shared with bench_diffusion.py.
    """
    from ilgate.policies.checkpoint import read_manifest
    from ilgate.workspace import find_workspace

    runs: list[dict[str, dict[int, float]]] = []
    ckpt = None
    for rep in range(args.repeats):
        walls: dict[str, dict[int, float]] = {"ilgate": {}, "lerobot": {}}
        for steps in (args.short, args.long):
            walls["ilgate"][steps], out = _timed(ilgate(steps), tmp / "ws", threads)
            ckpt = json.loads(out.strip().splitlines()[-1])["checkpoint_id"]
            out_dir = tmp / f"lerobot_out_{threads}_{rep}_{steps}"
            walls["lerobot"][steps], _ = _timed(lerobot(steps, out_dir), tmp, threads)
        runs.append(walls)
    manifest = read_manifest(find_workspace(tmp / "ws"), ckpt)
    # A long run that took no longer than the short one means other load swamped the measurement.
    per_run = [{name: (args.long - args.short) / (w[args.long] - w[args.short])
                if w[args.long] > w[args.short] else None for name, w in walls.items()} for walls in runs]
    valid = [r for r in per_run if None not in r.values()]
    if not valid:
        return {
            "threads": threads,
            "unreliable": "every repeat was swamped by other load; rerun on a quiet machine",
            "wall_s": [
                {n: {str(k): round(v, 2) for k, v in w.items()} for n, w in walls.items()} for walls in runs
            ],
        }
    rates = {name: statistics.median(r[name] for r in valid) for name in ("ilgate", "lerobot")}
    ratios = [r["ilgate"] / r["lerobot"] for r in valid]
    return {
        "threads": threads,
        "wall_s": [{name: {str(k): round(v, 2) for k, v in w.items()} for name, w in walls.items()}
                   for walls in runs],
        "steps_per_s": {name: round(r, 3) for name, r in rates.items()},
        "ratio_ilgate_over_lerobot": round(statistics.median(ratios), 3),
        "ratio_per_repeat": [round(r, 3) for r in ratios],
        "ilgate_loop_steps_per_s": round(manifest.measurements.steps_per_s, 3),
    }


if __name__ == "__main__":
    main()
