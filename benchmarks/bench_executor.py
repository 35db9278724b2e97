"""Executor overhead per control tick (µs, p50/p95/max), aggregation on and off, K = 10..50.

    .venv/bin/python benchmarks/bench_executor.py [--ticks 5000] [--json OUT]

The seed's worked timing example (004 §4.1): a 50 Hz controller, a new chunk every 5 ticks
(10 Hz), so K/5 chunks overlap at steady state. Every check is on: max age (K ticks, so no
chunk expires before it ends), a 20-dim state-divergence threshold, an action bound, phase and
authority. Chunks are built ahead and submitted on schedule with two ticks of latency; only
``submit`` and ``tick`` are timed (``time.perf_counter_ns`` around each call, GC left on as in a
real control loop). ``Chunk`` construction (once per inference) is timed separately.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from ilgate.runtime import Chunk, ChunkExecutor, ExecutorConfig

HZ, REQUEST_EVERY, LATENCY_TICKS, STATE_DIM, ACTION_DIM = 50, 5, 2, 20, 7


def _chunks(k: int, n_ticks: int, rng: np.random.Generator) -> list[tuple[int, Chunk]]:
    dt = 1.0 / HZ
    out = []
    for seq, t in enumerate(range(0, n_ticks, REQUEST_EVERY)):
        obs = t * dt
        out.append((t + LATENCY_TICKS, Chunk(
            checkpoint_id="ckpt-bench", config_hash="cfg", chunk_id=f"b{seq}", sequence=seq, obs_time=obs,
            clock_domain="sim", inference_start=obs, inference_end=obs + LATENCY_TICKS * dt,
            action_times=obs + dt * np.arange(k), max_age=k * dt, phase="transport",
            controller_mode="osc_pose_delta", calibration_epoch="e0", state=rng.normal(0, 0.01, STATE_DIM),
            actions=rng.uniform(-0.5, 0.5, (k, ACTION_DIM)))))
    return out


def bench(k: int, aggregate: bool, n_ticks: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    cfg = ExecutorConfig(
        clock_domain="sim",
        control_period=1.0 / HZ,
        aggregate=aggregate,
        aggregation_lambda=0.5,
        state_threshold=1.0,
        state_scale=(1.0,) * STATE_DIM,
        action_bound=1.0,
        max_age=k / HZ,
    )
    ex = ChunkExecutor(cfg)
    arrivals = _chunks(k, n_ticks, rng)
    state = np.zeros(STATE_DIM)
    tick_ns, submit_ns, contributors = [], [], []
    clock = time.perf_counter_ns
    i = 0
    for n in range(n_ticks):
        now = n / HZ
        while i < len(arrivals) and arrivals[i][0] <= n:
            t0 = clock()
            ex.submit(arrivals[i][1], now)
            submit_ns.append(clock() - t0)
            i += 1
        t0 = clock()
        out = ex.tick(now, state, "transport", "autonomous")
        tick_ns.append(clock() - t0)
        contributors.append(len(out.chunk_ids))
    warm = n_ticks // 10  # the first ticks fill the queue
    tk, sb = np.asarray(tick_ns[warm:]) / 1e3, np.asarray(submit_ns) / 1e3
    m = ex.metrics()
    return {
        "K": k,
        "aggregate": aggregate,
        "ticks": n_ticks - warm,
        "tick_us_p50": round(float(np.percentile(tk, 50)), 2),
        "tick_us_p95": round(float(np.percentile(tk, 95)), 2),
        "tick_us_max": round(float(tk.max()), 1),
        "submit_us_p50": round(float(np.percentile(sb, 50)), 2),
        "submit_us_p95": round(float(np.percentile(sb, 95)), 2),
        "mean_contributors": round(float(np.mean(contributors[warm:])), 2),
        "underrun_ticks": m.underrun_ticks,
    }


def chunk_build_us(k: int, n: int = 300) -> float:
    rng = np.random.default_rng(1)
    t0 = time.perf_counter_ns()
    _chunks(k, n * REQUEST_EVERY, rng)
    return (time.perf_counter_ns() - t0) / n / 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--json", type=str, default=None)
    args = ap.parse_args(argv)
    rows = []
    print(f"{'K':>3} {'aggregate':>9} {'tick p50 µs':>12} {'tick p95 µs':>12} {'tick max µs':>12} "
          f"{'submit p50 µs':>14} {'chunks/tick':>12} {'chunk build µs':>15}")
    for k in (10, 20, 30, 40, 50):
        build = round(chunk_build_us(k), 1)
        for aggregate in (True, False):
            r = bench(k, aggregate, args.ticks) | {"chunk_build_us": build}
            rows.append(r)
            print(
                f"{k:>3} {str(aggregate):>9} {r['tick_us_p50']:>12} {r['tick_us_p95']:>12} "
                f"{r['tick_us_max']:>12} "
                f"{r['submit_us_p50']:>14} {r['mean_contributors']:>12} {build:>15}"
            )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, sort_keys=True, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
