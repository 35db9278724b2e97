"""Chunk inference latency per rung on this CPU: `predict_chunk` p50 / p95 / max (ms).

    .venv/bin/python benchmarks/bench_inference.py CKPT [CKPT ...] [--calls 300]

Run inside a workspace (e.g. after `make demo`, with the ladder's checkpoints). Each checkpoint
is loaded through `load_checkpoint` (files verified, one torch thread, as the gates run it) and
called on histories of real test-split observations of its release, one new history per call.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--calls", type=int, default=300)
    args = ap.parse_args()

    from ilgate.policies.checkpoint import load_checkpoint
    from ilgate.release.frames import read_frames
    from ilgate.release.freeze import load_release
    from ilgate.workspace import find_workspace

    ws = find_workspace()
    print(f"{'stage':<16} {'K':>3} {'H_o':>4} {'p50 ms':>8} {'p95 ms':>8} {'max ms':>8}")
    for ident in args.checkpoints:
        policy = load_checkpoint(ws, ident)
        m = policy.manifest
        release, root = load_release(ws, m.release_id)
        keys = m.features.observation_keys
        ep = release.split_episodes("test")[0]
        frames = read_frames(root, keys, [ep]).episode(ep)
        history = [{k: frames[k][t] for k in keys} for t in range(len(frames[keys[0]]))]
        for t in range(5):  # warm-up
            policy.predict_chunk(history[: t + 1])
        times = []
        for i in range(args.calls):
            t = i % len(history)
            start = time.perf_counter()
            policy.predict_chunk(history[: t + 1])
            times.append((time.perf_counter() - start) * 1000)
        p50, p95 = np.percentile(times, [50, 95])
        print(
            f"{m.stage:<16} {m.chunk_size:>3} {m.n_obs_steps:>4} {p50:>8.2f} {p95:>8.2f} {max(times):>8.2f}"
        )


if __name__ == "__main__":
    main()
