"""How the window study's cost grows with the window W: one training step, and one whole study cell.

Steps (default): for each window stage (window_mlp, window_bc, latent_forecast) and W in 1, 8,
32, 64, one training step's forward + backward at the preset's size and batch (the optimizer
step is run, not timed). Cells (``--cells``): one study cell end to end — `ilgate.study.train_cell`
on synthetic episodes shaped like a Square release (D = 32, A = 7, 200-frame episodes), the
preset's schedule, ``--cell-steps`` optimizer steps, then scoring the test split — its wall
seconds and steps per second.

Memory, and how it is measured: every configuration runs in a fresh subprocess, so the process's
RSS high-water mark (getrusage ru_maxrss) starts clean. A step's figure is that high-water mark
after the timed steps minus the one taken after the model, optimizer and batch were built: the
extra memory a step needs (activations, gradients, Adam's state on first use, allocator slack).
A cell's figure is the subprocess's whole peak RSS (data, model, training, scoring). tracemalloc
would miss both: torch's CPU tensors are not allocated through Python's allocator. On CUDA a
step's figure is torch.cuda.max_memory_allocated over the steps minus what was allocated before.

Times are wall clock (p50, p90) and, beside them, the process's CPU time per step (one thread:
what the step costs on an idle core; on a busy shared machine wall time is several times that).
The ratio it reports: peak step memory at W = 64 over W = 1 per stage (linear in W: activations
are (B, W, d_model) and the MLP's input layer is W·D wide).

    python benchmarks/bench_latent_forecast.py [--preset ilgate|seed000] [--cells] \
        [--device cpu|cuda] [--json]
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
STAGES = ("window_mlp", "window_bc", "latent_forecast")
OBS_DIM, ACTION_DIM = 32, 7  # OBS_DIM ~ proprio + object state of a robosuite task
EPISODES, EPISODE_LEN = {"train": 24, "val": 3, "test": 3}, 200  # ~ a 30-episode Square release


def _preset(name: str):
    from ilgate.study import PRESETS

    return PRESETS[name]


def _model(stage: str, window: int, preset: str):
    from ilgate.policies import REGISTRY
    from ilgate.study.cell import policy_overrides

    st = REGISTRY[stage]
    cfg = st.config_cls(obs_dim=OBS_DIM, action_dim=ACTION_DIM,
                        **policy_overrides(st, _preset(preset).model, window))
    return st.model_cls(cfg)


def one_step(
    stage: str, window: int, preset: str, device: str, threads: int, warmup: int, steps: int
) -> dict:
    import torch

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
    model = _model(stage, window, preset).to(device).train()
    batch_size = _preset(preset).train["batch_size"]
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    batch = {
        OBS_WINDOW: torch.randn(batch_size, window, OBS_DIM),  # (B, W, D)
        PAD_MASK: torch.zeros(batch_size, window, dtype=torch.bool),  # (B, W)
        NEXT_OBS_WINDOW: torch.randn(batch_size, window, OBS_DIM),  # (B, W, D)
        NEXT_PAD_MASK: torch.zeros(batch_size, window, dtype=torch.bool),  # (B, W)
        NEXT_VALID: torch.ones(batch_size, dtype=torch.bool),  # (B,)
        ACTION: torch.randn(batch_size, ACTION_DIM),  # (B, A)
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
    times, cpu = [], []
    for i in range(warmup + steps):
        opt.zero_grad(set_to_none=True)
        sync()
        t0, c0 = time.perf_counter(), time.process_time()
        total, _ = model.loss(batch)
        total.backward()
        sync()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        opt.step()  # untimed, but run so the optimizer's state counts in the memory figure
    peak_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    if cuda:
        peak_mib = (torch.cuda.max_memory_allocated() - cuda0) / 2**20
    times.sort()
    return {
        "kind": "step",
        "stage": stage,
        "n_obs_steps": window,
        "preset": preset,
        "batch": batch_size,
        "params": sum(p.numel() for p in model.parameters()),
        "step_ms_p50": 1e3 * statistics.median(times),
        "step_ms_p90": 1e3 * times[int(0.9 * (len(times) - 1))],
        "cpu_ms_p50": 1e3 * statistics.median(cpu),
        "peak_mib": peak_mib,
        "memory": "cuda_max_allocated_delta" if cuda else "rss_highwater_delta",
        "device": device,
        "threads": threads,
    }


def one_cell(stage: str, window: int, preset: str, cell_steps: int) -> dict:
    import numpy as np

    from ilgate.policies.base import FeatureLayout
    from ilgate.release.frames import EpisodeArrays
    from ilgate.study import train_cell

    obs, act = "observation.state", "action"
    layout = FeatureLayout(
        state_key=obs,
        env_state_key=None,
        action_key=act,
        observation_keys=(obs,),
        dims={obs: OBS_DIM, act: ACTION_DIM},
        normalization={obs: "mean_std", act: "mean_std"},
        fps=20,
    )
    stats = {k: {"mean": np.zeros(d, np.float32), "std": np.ones(d, np.float32)}
             for k, d in ((obs, OBS_DIM), (act, ACTION_DIM))}
    rng = np.random.default_rng(0)

    def split(n: int) -> EpisodeArrays:
        N = n * EPISODE_LEN
        x = np.cumsum(rng.standard_normal((N, OBS_DIM)).astype(np.float32) * 0.1, axis=0)  # smooth-ish states
        a = np.tanh(x[:, :ACTION_DIM] - np.roll(x[:, :ACTION_DIM], 2, axis=0)).astype(np.float32)
        lengths = np.full(n, EPISODE_LEN, dtype=np.int64)
        return EpisodeArrays(columns={obs: x, act: a}, starts=np.arange(n, dtype=np.int64) * EPISODE_LEN,
                             lengths=lengths, episode_index=np.arange(n, dtype=np.int64))

    data = {k: split(n) for k, n in EPISODES.items()}
    t0 = time.perf_counter()
    cell = train_cell(stage, window, 0, layout, stats, data, preset=_preset(preset), steps=cell_steps)
    wall = time.perf_counter() - t0
    rec = cell.record
    return {"kind": "cell", "stage": stage, "n_obs_steps": window, "preset": preset, "params": rec["params"],
            "steps_run": rec["steps_run"], "train_s": cell.train_s, "score_s": cell.score_s, "cell_s": wall,
            "steps_per_s": rec["steps_run"] / cell.train_s, "train_cpu_s": cell.train_cpu_s,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "threads": 1}


def run(
    kind: str, preset: str, device: str, threads: int, warmup: int, steps: int, cell_steps: int
) -> list[dict]:
    """Every (stage, W) in its own subprocess; returns one row each."""
    rows = []
    for stage in STAGES:
        for w in WINDOWS:
            cmd = [
                sys.executable,
                os.path.abspath(__file__),
                "--one",
                kind,
                stage,
                str(w),
                "--preset",
                preset,
                "--device",
                device,
                "--threads",
                str(threads),
                "--warmup",
                str(warmup),
                "--steps",
                str(steps),
                "--cell-steps",
                str(cell_steps),
            ]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            rows.append(json.loads(out.strip().splitlines()[-1]))
    return rows


def table(rows: list[dict]) -> str:
    r0 = rows[0]
    if r0["kind"] == "step":
        head = (
            f"{'stage':<16} {'W':>3} {'params':>9} {'p50 ms':>8} {'p90 ms':>8} {'cpu ms':>8} {'peak MiB':>9}"
        )
        lines = [head, "-" * len(head)]
        lines += [f"{r['stage']:<16} {r['n_obs_steps']:>3} {r['params']:>9} {r['step_ms_p50']:>8.1f} "
                  f"{r['step_ms_p90']:>8.1f} {r['cpu_ms_p50']:>8.1f} {r['peak_mib']:>9.1f}" for r in rows]
        lines.append(
            f"preset {r0['preset']}, batch {r0['batch']}, fwd+bwd, {r0['device']}, {r0['threads']} "
            "thread(s), "
            f"memory = {r0['memory']}"
        )
        for stage in STAGES:
            mine = {r["n_obs_steps"]: r for r in rows if r["stage"] == stage}
            lo, hi = mine[WINDOWS[0]]["peak_mib"], mine[WINDOWS[-1]]["peak_mib"]
            lines.append(f"{stage}: peak step memory W={WINDOWS[-1]} / W={WINDOWS[0]} = "
                         f"{hi / max(lo, 1e-9):.1f}x ({lo:.0f} -> {hi:.0f} MiB)")
        return "\n".join(lines)
    head = (f"{'stage':<16} {'W':>3} {'params':>9} {'steps':>6} {'steps/s':>8} {'train s':>8} {'cpu s':>8} "
            f"{'score s':>8} {'peak MiB':>9}")
    lines = [head, "-" * len(head)]
    lines += [
        f"{r['stage']:<16} {r['n_obs_steps']:>3} {r['params']:>9} {r['steps_run']:>6} "
        f"{r['steps_per_s']:>8.1f} "
        f"{r['train_s']:>8.1f} {r['train_cpu_s']:>8.1f} {r['score_s']:>8.2f} {r['peak_rss_mib']:>9.0f}"
        for r in rows
    ]
    frames = EPISODES["train"] * EPISODE_LEN
    lines.append(f"preset {r0['preset']}, one study cell on {frames} synthetic train frames (D={OBS_DIM}), "
                 f"1 training thread, peak = the subprocess's whole RSS high-water mark")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--one", nargs=3, metavar=("KIND", "STAGE", "W"), help=argparse.SUPPRESS)
    p.add_argument("--preset", default="ilgate", choices=("ilgate", "seed000"))
    p.add_argument("--cells", action="store_true", help="time whole study cells instead of single steps")
    p.add_argument("--cell-steps", type=int, default=200, help="optimizer steps per timed cell")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--json", action="store_true", help="print the rows as sorted JSON")
    a = p.parse_args()
    if a.one:
        kind, stage, w = a.one
        row = (one_cell(stage, int(w), a.preset, a.cell_steps) if kind == "cell" else
               one_step(stage, int(w), a.preset, a.device, a.threads, a.warmup, a.steps))
        print(json.dumps(row, sort_keys=True))
        return
    rows = run("cell" if a.cells else "step", a.preset, a.device, a.threads, a.warmup, a.steps, a.cell_steps)
    print(json.dumps(rows, sort_keys=True, indent=1) if a.json else table(rows))


if __name__ == "__main__":
    main()
