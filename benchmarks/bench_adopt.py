"""What `ilgate adopt` costs over the least it must do: a bare copy + sha256 of the folder.

    .venv/bin/python benchmarks/bench_adopt.py [--repeats 3] [--json OUT]

The folder is a real one: `lerobot-train --policy.type=act` at lerobot's default ACT size (dim_model
512, ~40 M parameters here without a camera; one optimizer step, so the weights are what a team
ships, only untrained) on an `ilgate export train-split` of a small synthetic release. Each repeat
adopts it under a new --stage name (a new checkpoint id, so nothing is reused) and, interleaved,
copies the folder and hashes every file the way adopt's minimum would (shutil.copyfile + sha256).
Adopt's extra work is the checks (file names, config, processor steps, safetensors headers), a
second hash pass (the copy is what is checked and stored), one trial load through lerobot and the
statistics comparison. The first adopt, which pays lerobot's imports, is reported apart.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _copy_and_hash(src: Path, dest: Path) -> None:
    dest.mkdir()
    for p in sorted(src.iterdir()):
        shutil.copyfile(p, dest / p.name)
        h = hashlib.sha256()
        with open(dest / p.name, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    from ilgate.policies.adopt import adopt
    from ilgate.processor import ProcessorConfig, freeze_processor
    from ilgate.release.export import export_train_split
    from ilgate.release.freeze import FreezeOptions, freeze_dataset
    from ilgate.release.synthetic import write_so100_dataset
    from ilgate.workspace import init_workspace

    with tempfile.TemporaryDirectory(prefix="bench-adopt-") as tmp:
        root = Path(tmp)
        (root / "robot.toml").write_text(
            'action_kind = "joint_position"\nunits = "deg"\ngrippers = ["gripper"]\n'
        )
        ws = init_workspace(root / "ws", no_sim=True)
        rel = freeze_dataset(
            ws,
            write_so100_dataset(root / "source", 16, with_object=True),
            FreezeOptions(robot_card=root / "robot.toml"),
        )
        proc = freeze_processor(ws, rel.release_id, ProcessorConfig())
        export_train_split(ws, rel.release_id, root / "train")
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
        subprocess.run(
            [
                str(Path(sys.executable).with_name("lerobot-train")),
                "--dataset.repo_id=local/train",
                f"--dataset.root={root / 'train'}",
                "--policy.type=act",
                "--policy.device=cpu",
                "--policy.push_to_hub=false",
                "--wandb.enable=false",
                "--num_workers=0",
                "--steps=1",
                "--batch_size=2",
                "--save_freq=1",
                f"--output_dir={root / 'out'}",
            ],
            env=env,
            check=True,
            capture_output=True,
        )
        folder = root / "out" / "checkpoints" / "000001" / "pretrained_model"
        size_mb = sum(p.stat().st_size for p in folder.iterdir()) / 1e6

        t0 = time.perf_counter()
        adopt(ws, folder, rel.release_id, proc.processor_id, "bench_first")
        first_s = time.perf_counter() - t0
        adopt_s, bare_s = [], []
        for i in range(args.repeats):
            t0 = time.perf_counter()
            _copy_and_hash(folder, root / f"bare{i}")
            bare_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            adopt(ws, folder, rel.release_id, proc.processor_id, f"bench_{i}")
            adopt_s.append(time.perf_counter() - t0)
    out = {
        "folder_mb": round(size_mb, 1),
        "first_adopt_s": round(first_s, 3),
        "adopt_s": round(statistics.median(adopt_s), 3),
        "copy_hash_s": round(statistics.median(bare_s), 3),
        "ratio": round(statistics.median(adopt_s) / statistics.median(bare_s), 2),
    }
    print(
        f"adopt of a {out['folder_mb']} MB lerobot-train ACT folder: {out['adopt_s']} s (median of "
        f"{args.repeats}; first, with lerobot's imports, {out['first_adopt_s']} s) against a bare copy + "
        f"sha256 {out['copy_hash_s']} s: ratio {out['ratio']}"
    )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
