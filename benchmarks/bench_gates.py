"""Gate-runner overhead: the simulation gate's wall time against raw robosuite stepping plus the
same number of policy calls (issue 3; target <= 10 % over).

Setup (once, cached under --data): 12 scripted Lift episodes -> release -> processor -> a BC
checkpoint with the stage's default network, trained a few steps (its rollouts mostly run to
the horizon, which is what a benchmark wants: many steps per episode).

Per repeat, in one process, interleaved so machine load hits both sides alike:
- gate: ``SimulationGate.run`` on N held-out seeds, no baseline: SimEnv (projection, features,
  contact-force sampling), calibration bias, per-episode bookkeeping, the progress callback;
- raw: ``robosuite.make`` with the same arguments, reset + the same number of ``env.step`` calls
  per episode (replaying actions the gate sent), plus the same number of
  ``policy.select_action`` calls on recorded observations (``reset()`` at each episode start).
Overhead = gate / raw - 1: the median of the per-repeat ratios (each pair ran back to back, so
a load spike on a shared machine hits one pair, not one side), and the ratio of the totals —
in wall time, and in this process's CPU time (``time.process_time``; everything here runs on one
thread, so CPU time is the work done, whatever the other tenants of a shared machine do).

    python benchmarks/bench_gates.py [--episodes 10] [--repeats 3] [--data bench-data/gates] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("MUJOCO_GL", "egl")

TRAIN = {"train": {"steps": 20, "batch_size": 16, "val_every": 10}}


def setup(data: Path) -> tuple:
    from ilgate.workspace import find_workspace, init_workspace

    marker = data / "checkpoint.txt"
    if marker.exists():
        return find_workspace(data / "ws"), marker.read_text().strip()
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset
    from ilgate.sim.collect import collect
    from ilgate.train.loop import train

    ws = init_workspace(data / "ws")
    if not (data / "lift").exists():
        collect("lift", 12, 0, data / "lift", progress=False)
    release = freeze_dataset(ws, data / "lift")
    proc = freeze_processor(ws, release.release_id)
    ckpt = train(ws, "bc", release.release_id, proc.processor_id, config=TRAIN, seed=0, progress=False)
    marker.write_text(ckpt.checkpoint_id)
    return ws, ckpt.checkpoint_id


def gate_context(ws, checkpoint: str, episodes: int, scratch: Path):
    from ilgate.gates import GATES
    from ilgate.gates.base import GateConfig, RunContext
    from ilgate.gates.runner import held_out_seeds, load_inputs

    inputs = load_inputs(ws, checkpoint)
    opts = GATES["simulation"].Options(episodes=episodes)
    cfg = GateConfig(name="simulation", owner="coverage/model", options=opts)
    seeds = held_out_seeds(inputs.release, opts.seed, episodes)
    counter = {"n": 0}

    class _Bar:  # the cheapest progress callback: what --json runs pay
        def __enter__(self):
            return lambda n=1: counter.__setitem__("n", counter["n"] + n)

        def __exit__(self, *exc):
            return False

    return inputs, RunContext(
        workspace=ws, candidate=inputs.candidate, baseline=None, release=inputs.release,
        release_path=inputs.release_path, processor=inputs.processor, config=cfg, seeds=seeds,
        episodes=episodes, artifacts_dir=scratch / "artifacts/simulation", report_dir=scratch,
        progress=lambda d, t: _Bar())


def record(inputs, seeds) -> tuple[list, list]:
    """Observations and sent actions of one gate-like episode, for the raw side to replay."""
    from ilgate.sim.envs import apply_bias, make_env

    card = inputs.release.task_card
    env = make_env(card.task, seeds[0], horizon=card.horizon)
    obs, observations, actions = env.reset(seed=seeds[0]), [], []
    inputs.candidate.reset()
    while True:
        observed = apply_bias(obs, card, "cal0")
        observations.append(observed)
        step = env.step(inputs.candidate.select_action(observed))
        actions.append(step.sent_action.astype("float64"))
        obs = step.obs
        if step.done:
            break
    env.close()
    return observations, actions


def raw(inputs, seeds, lengths, observations, actions) -> tuple[float, float]:
    import robosuite

    from ilgate.sim import tasks

    card = inputs.release.task_card
    policy = inputs.candidate
    t0, c0 = time.perf_counter(), time.process_time()
    env = robosuite.make(card.env_name, robots="Panda", has_renderer=False, has_offscreen_renderer=False,
                         use_camera_obs=False, control_freq=tasks.FPS, horizon=10 * card.horizon,
                         ignore_done=True, hard_reset=False, seed=seeds[0])
    for seed, n in zip(seeds, lengths):
        env.reset()
        for t in range(n):
            env.step(actions[t % len(actions)])
    env.close()
    t_env, c_env = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    for n in lengths:
        policy.reset()
        for t in range(n):
            policy.select_action(observations[t % len(observations)])
    return t_env, time.perf_counter() - t0, c_env + time.process_time() - c0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data", type=Path, default=Path("bench-data/gates"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import torch

    from ilgate.gates import GATES

    torch.set_num_threads(args.threads)
    ws, checkpoint = setup(args.data.absolute())
    scratch = args.data.absolute() / "scratch"
    inputs, ctx = gate_context(ws, checkpoint, args.episodes, scratch)
    observations, actions = record(inputs, ctx.seeds)
    gate_s, env_s, policy_s, gate_cpu, raw_cpu, steps = [], [], [], [], [], None
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = GATES["simulation"].run(ctx)
        gate_s.append(time.perf_counter() - t0)
        gate_cpu.append(time.process_time() - c0)
        rows = json.loads((scratch / "artifacts/simulation/episodes.json").read_text())["candidate"]
        lengths = [r["length"] for r in rows]
        steps = sum(lengths)
        e, p, c = raw(inputs, ctx.seeds, lengths, observations, actions)
        env_s.append(e)
        policy_s.append(p)
        raw_cpu.append(c)
    raw_s = [e + p for e, p in zip(env_s, policy_s)]
    out = {
        "checkpoint": checkpoint, "episodes": args.episodes, "steps": steps, "repeats": args.repeats,
        "torch_threads": args.threads, "success_rate": result.metrics["success_rate"],
        "gate_s": gate_s, "raw_env_s": env_s, "policy_s": policy_s,
        "gate_steps_per_s": steps / statistics.median(gate_s),
        "raw_env_steps_per_s": steps / statistics.median(env_s),
        "policy_ms_per_call": 1000 * statistics.median(policy_s) / steps,
        "overhead_pct_median": 100 * (statistics.median(g / r for g, r in zip(gate_s, raw_s)) - 1),
        "overhead_pct_total": 100 * (sum(gate_s) / sum(raw_s) - 1),
        "overhead_pct_min": 100 * (min(gate_s) / min(raw_s) - 1),
        "gate_cpu_s": gate_cpu, "raw_cpu_s": raw_cpu,
        "cpu_overhead_pct_median": 100 * (statistics.median(g / r for g, r in zip(gate_cpu, raw_cpu)) - 1),
        "cpu_overhead_pct_total": 100 * (sum(gate_cpu) / sum(raw_cpu) - 1),
        "target_pct": 10.0,
    }
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        print(f"simulation gate, {args.episodes} episodes, {steps} steps, {args.repeats} repeats "
              f"(torch threads {args.threads})")
        print(f"  gate          {statistics.median(gate_s):7.2f} s  ({out['gate_steps_per_s']:.0f} steps/s)")
        print(f"  raw robosuite {statistics.median(env_s):7.2f} s  ({out['raw_env_steps_per_s']:.0f} steps/s)")
        print(f"  policy calls  {statistics.median(policy_s):7.2f} s  ({out['policy_ms_per_call']:.2f} ms/call)")
        print(f"  overhead      {out['overhead_pct_median']:+.1f} % (median of pairs), "
              f"{out['overhead_pct_total']:+.1f} % (totals), {out['overhead_pct_min']:+.1f} % (min vs min) wall; "
              f"{out['cpu_overhead_pct_median']:+.1f} % (median), {out['cpu_overhead_pct_total']:+.1f} % (totals) "
              "CPU time; target <= +10 %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
