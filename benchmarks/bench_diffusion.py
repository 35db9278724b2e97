"""Training throughput of the diffusion rung: `ilgate train --stage diffusion` against lerobot's own
`lerobot-train --policy.type=diffusion`, same data, same network, same steps.

Same data: ilgate trains on the release's train split; lerobot-train reads `ilgate export
train-split` of that release (the same train episodes, lerobot's own writer). Same network: every
field of the diffusion rung's default config, passed to lerobot-train as `--policy.*` (down_dims,
horizon, n_obs_steps, n_action_steps, the DDIM scheduler and its 10 inference steps, no sample
clipping, ...); the rest at lerobot's defaults on both sides. lerobot-train samples every frame too
(`drop_n_last_frames=0`). Its normalisation stays lerobot's MIN_MAX where ilgate's processor says
MEAN_STD: one affine map per frame either way, not a cost either run notices. Same batch size,
CPU, each command in a fresh process, the same torch thread count for both (OMP_NUM_THREADS for
lerobot-train, `train.num_threads` for ilgate).

Steps per second by differencing, as bench_train.py measures ACT (its `measure`: a short and a
long run of each tool, (long - short) / (wall_long - wall_short), tools alternating): start-up
cancels out; ilgate's val scoring every 100 steps and its saved resume state every 200 count
against it.

    python benchmarks/bench_diffusion.py [--short 30] [--long 330] [--episodes 30] [--batch 16]
                                         [--repeats 1] [--threads 1] [--json]
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from bench_train import arguments, ilgate_cmd, lerobot_cmd, make_release, measure, print_rates  # a sibling
from ilgate.policies.diffusion import DiffusionPolicyConfig

# The diffusion rung's defaults, every field, spelt for both CLIs (clip_sample_range: None for the
# release's mean_std action, i.e. lerobot's clip_sample=false).
NETWORK = DiffusionPolicyConfig().model_dump(mode="json", exclude={"clip_sample_range"})


def lerobot_flags() -> dict[str, str]:
    def spelt(v) -> str:
        return f"[{','.join(map(str, v))}]" if isinstance(v, list) else json.dumps(v).strip('"')

    return {**{k: spelt(v) for k, v in NETWORK.items()}, "clip_sample": "false", "drop_n_last_frames": "0"}


def main() -> None:
    ap = arguments(__doc__, 30, 330, "1")
    ap.add_argument("--batch", type=int, default=16)
    args = ap.parse_args()

    from ilgate.release.export import export_train_split
    from ilgate.workspace import find_workspace

    with tempfile.TemporaryDirectory(prefix="bench_diffusion_") as tmp:
        tmp = Path(tmp)
        release, proc, _ = make_release(tmp / "ws", args.episodes)
        lineage = export_train_split(find_workspace(tmp / "ws"), release, tmp / "train_split")
        results = []
        for threads in [int(t) for t in args.threads.split(",")]:
            config = tmp / f"bench_{threads}.toml"
            config.write_text("[policy]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in NETWORK.items())
                              + f"[train]\nnum_threads = {threads}\n")
            results.append(measure(
                args, tmp, threads,
                lambda steps, cfg=config: ilgate_cmd(release, proc, cfg, steps, "diffusion", args.batch),
                lambda steps, out: lerobot_cmd(tmp / "train_split", out, steps, policy="diffusion",
                                               network=lerobot_flags(), batch=args.batch)))
            # On stderr at once: survives a later kill.
            print(json.dumps(results[-1], sort_keys=True), file=sys.stderr, flush=True)
    result = {
        "benchmark": "train_throughput_diffusion", "network": NETWORK, "batch_size": args.batch,
        "train_frames": lineage["frames"], "train_episodes": len(lineage["episodes"]),
        "steps": [args.short, args.long], "cpu_count": os.cpu_count(), "load_average_after": os.getloadavg(),
        "by_threads": results, "ratio_ilgate_over_lerobot": results[0].get("ratio_ilgate_over_lerobot"),
        "target": ">= 1.0",
    }
    if args.json:
        print(json.dumps(result, indent=2, sort_keys=True))
        return
    print_rates(results)
    print(f"batch {args.batch}, {lineage['frames']} train frames, "
          f"load average after {result['load_average_after']}")


if __name__ == "__main__":
    main()
