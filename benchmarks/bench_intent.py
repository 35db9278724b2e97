"""What the intent rung costs against act at the same width: one training step and one chunk.

    python benchmarks/bench_intent.py [--width 256] [--steps 30] [--calls 200] [--batch 64] [--json]

Both rungs are built by their registry stages on one synthetic release (``write_ilgate_dataset``,
24 episodes) at the same width (act's ``dim_model`` = intent's ``d_model`` = ``--width``) and the
same chunk (K = 10, H_e = 5); act with its cVAE, intent with its three views (labels on every
train episode, so every view is exercised). Timed:

- a training step: the loss forward + backward + optimizer step on a batch of ``--batch`` frames
  (p50 over ``--steps`` after 3 warm-up steps, one thread);
- a chunk: ``predict_chunk`` on one observation through the loaded checkpoint's inference path
  (intent told a label; p50 and p95 over ``--calls``).

The ratios printed are intent / act. One thread, wall clock, interleaved in blocks so a busy core
slows both alike. Deadline misses in delay_drop come from a gate run (the note gives them).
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from ilgate.policies import REGISTRY  # noqa: E402
from ilgate.policies.base import Instruction, InstructionKind, layout_for  # noqa: E402
from ilgate.processor import freeze_processor, lerobot_stats  # noqa: E402
from ilgate.release.frames import read_frames  # noqa: E402
from ilgate.release.freeze import freeze_dataset, load_release  # noqa: E402
from ilgate.release.synthetic import write_ilgate_dataset  # noqa: E402
from ilgate.workspace import init_workspace  # noqa: E402


def configs(width: int) -> dict[str, dict]:
    return {"act": {"dim_model": width, "chunk_size": 10, "n_action_steps": 5},
            "intent": {"d_model": width, "chunk_size": 10, "n_action_steps": 5, "label_fraction": 1.0}}


def p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_intent_"))
    ws = init_workspace(tmp / "ws")
    rel = freeze_dataset(ws, write_ilgate_dataset(tmp / "src", n_episodes=24))
    proc = freeze_processor(ws, rel.release_id)
    release, root = load_release(ws, rel.release_id)
    layout = layout_for(release, proc)
    frames = read_frames(root, [*proc.observation_keys, proc.action_key], release.split_episodes("train"))
    test = read_frames(root, list(proc.observation_keys), release.split_episodes("test")[:1])
    obs = [{k: test.columns[k][t] for k in proc.observation_keys} for t in range(8)]

    built = {}
    for name, overrides in configs(args.width).items():
        stage = REGISTRY[name]
        cfg = stage.config(overrides, layout)
        torch.manual_seed(0)
        policy = stage.build(cfg, layout, lerobot_stats(proc), "cpu")
        source = policy.batches(frames)
        opt = torch.optim.AdamW(policy.module.parameters(), lr=1e-4)
        folder = tmp / name
        policy.save(folder)
        live = stage.load(folder, layout)
        if live.conditioned:
            live = live.instructed(Instruction(InstructionKind.LABEL, label=live.labels()[0]))
        params = sum(t.numel() for t in policy.module.parameters())
        built[name] = (policy, source, opt, live, params)

    gen = torch.Generator().manual_seed(0)
    step_s: dict[str, list[float]] = {n: [] for n in built}
    chunk_s: dict[str, list[float]] = {n: [] for n in built}
    for block in range(args.steps + 3):
        for name, (policy, source, opt, _, _) in built.items():
            idx = torch.randint(len(source), (args.batch,), generator=gen)
            policy.module.train()
            t0 = time.perf_counter()
            loss, _ = policy.loss(source.batch(idx))
            opt.zero_grad()
            loss.backward()
            opt.step()
            if block >= 3:
                step_s[name].append(time.perf_counter() - t0)
    for _ in range(args.calls):
        for name, (*_, live, _) in built.items():
            t0 = time.perf_counter()
            live.predict_chunk(obs)
            chunk_s[name].append(time.perf_counter() - t0)

    rows = {n: {"params": built[n][4], "step_ms_p50": 1e3 * statistics.median(step_s[n]),
                "chunk_ms_p50": 1e3 * statistics.median(chunk_s[n]), "chunk_ms_p95": 1e3 * p(chunk_s[n], 95)}
            for n in built}
    ratios = {"step_p50": rows["intent"]["step_ms_p50"] / rows["act"]["step_ms_p50"],
              "chunk_p50": rows["intent"]["chunk_ms_p50"] / rows["act"]["chunk_ms_p50"]}
    out = {"width": args.width, "batch": args.batch, "rows": rows, "intent_over_act": ratios}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"width {args.width}, batch {args.batch}, one thread")
    for n, r in rows.items():
        print(f"  {n:7s} {r['params'] / 1e6:6.2f} M params  step p50 {r['step_ms_p50']:7.1f} ms  "
              f"chunk p50 {r['chunk_ms_p50']:6.2f} ms  p95 {r['chunk_ms_p95']:6.2f} ms")
    print(f"  intent / act: step {ratios['step_p50']:.2f}x, chunk {ratios['chunk_p50']:.2f}x")


if __name__ == "__main__":
    main()
