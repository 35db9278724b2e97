"""How the window rungs' training cost grows with the window W (issue 4's latent_forecast benchmark).

For each stage (latent_forecast, window_bc) and W in 1, 8, 32, 64: one training step's
forward + backward on a batch of 64 (the optimizer step is not timed), d_model 128, 2 layers.

Memory, and how it is measured: every configuration runs in a fresh subprocess, so the process's
RSS high-water mark (getrusage ru_maxrss) starts clean. The figure is that high-water mark after
the timed steps minus the one taken after the model, optimizer and batch were built: the extra
memory a step needs (activations, gradients, Adam's state on first use, allocator slack).
tracemalloc would miss it: torch's CPU tensors are not allocated through Python's allocator.
On CUDA the figure is torch.cuda.max_memory_allocated over the steps minus what was allocated
before them (exact tensor bytes, no allocator slack).

    python benchmarks/bench_latent_forecast.py [--device cpu|cuda] [--threads 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

WINDOWS = (1, 8, 32, 64)
STAGES = ("latent_forecast", "window_bc")
BATCH, OBS_DIM, ACTION_DIM = 64, 32, 7  # OBS_DIM ~ proprio + object state of a robosuite task
MODEL = dict(d_model=128, n_layers=2, n_heads=4, latent_dim=128, dropout=0.1)


def one(stage: str, window: int, device: str, threads: int, warmup: int, steps: int) -> dict:
    import torch

    from ilgate.policies.latent_forecast import LatentForecast, LatentForecastConfig
    from ilgate.policies.window_bc import WindowBC, WindowBCConfig
    from ilgate.policies.window_data import (
        ACTION,
        NEXT_OBS_WINDOW,
        NEXT_PAD_MASK,
        NEXT_VALID,
        OBS_WINDOW,
        PAD_MASK,
    )

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    common = dict(obs_dim=OBS_DIM, action_dim=ACTION_DIM, n_obs_steps=window)
    if stage == "latent_forecast":
        model = LatentForecast(LatentForecastConfig(**common, **MODEL))
    else:
        model = WindowBC(WindowBCConfig(**common, **{k: v for k, v in MODEL.items() if k != "latent_dim"}))
    model.to(device).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    batch = {
        OBS_WINDOW: torch.randn(BATCH, window, OBS_DIM),  # (B, W, D)
        PAD_MASK: torch.zeros(BATCH, window, dtype=torch.bool),  # (B, W)
        NEXT_OBS_WINDOW: torch.randn(BATCH, window, OBS_DIM),  # (B, W, D)
        NEXT_PAD_MASK: torch.zeros(BATCH, window, dtype=torch.bool),  # (B, W)
        NEXT_VALID: torch.ones(BATCH, dtype=torch.bool),  # (B,)
        ACTION: torch.randn(BATCH, ACTION_DIM),  # (B, A)
    }
    batch = {k: v.to(device) for k, v in batch.items()}
    cuda = device.startswith("cuda")

    def sync():
        if cuda:
            torch.cuda.synchronize()

    sync()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    if cuda:
        torch.cuda.reset_peak_memory_stats()
        cuda0 = torch.cuda.memory_allocated()
    times = []
    for i in range(warmup + steps):
        opt.zero_grad(set_to_none=True)
        sync()
        t0 = time.perf_counter()
        total, _ = model.loss(batch)
        total.backward()
        sync()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
        opt.step()  # untimed, but run so Adam's state counts in the memory figure
    peak_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    if cuda:
        peak_mib = (torch.cuda.max_memory_allocated() - cuda0) / 2**20
    times.sort()
    return {
        "stage": stage,
        "n_obs_steps": window,
        "params": sum(p.numel() for p in model.parameters()),
        "step_ms_p50": 1e3 * statistics.median(times),
        "step_ms_p90": 1e3 * times[int(0.9 * (len(times) - 1))],
        "peak_mib": peak_mib,
        "memory": "cuda_max_allocated_delta" if cuda else "rss_highwater_delta",
        "device": device,
        "threads": threads,
    }


def run(device: str = "cpu", threads: int = 1, warmup: int = 3, steps: int = 20) -> list[dict]:
    """Every (stage, W) in its own subprocess; returns one row each."""
    rows = []
    for stage in STAGES:
        for w in WINDOWS:
            cmd = [sys.executable, os.path.abspath(__file__), "--one", stage, str(w), "--device", device]
            cmd += ["--threads", str(threads), "--warmup", str(warmup), "--steps", str(steps)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            rows.append(json.loads(out.strip().splitlines()[-1]))
    return rows


def table(rows: list[dict]) -> str:
    head = f"{'stage':<16} {'W':>3} {'params':>8} {'p50 ms':>8} {'p90 ms':>8} {'peak MiB':>9}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['stage']:<16} {r['n_obs_steps']:>3} {r['params']:>8} {r['step_ms_p50']:>8.1f} "
            f"{r['step_ms_p90']:>8.1f} {r['peak_mib']:>9.1f}"
        )
    r = rows[0]
    lines.append(f"batch {BATCH}, fwd+bwd, {r['device']}, {r['threads']} thread(s), memory = {r['memory']}")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--one", nargs=2, metavar=("STAGE", "W"), help=argparse.SUPPRESS)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--json", action="store_true", help="print the rows as sorted JSON")
    a = p.parse_args()
    if a.one:
        print(json.dumps(one(a.one[0], int(a.one[1]), a.device, a.threads, a.warmup, a.steps), sort_keys=True))
        return
    rows = run(a.device, a.threads, a.warmup, a.steps)
    print(json.dumps(rows, sort_keys=True, indent=1) if a.json else table(rows))


if __name__ == "__main__":
    main()
