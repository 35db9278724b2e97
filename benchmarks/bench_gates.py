"""Gate-runner overhead: the executor-path simulation gate's wall time against raw robosuite
stepping plus the same policy calls (issues 3 and 9; target <= 10 % over).

Setup (once per stage, cached under --data): 12 scripted Lift episodes -> release -> processor
-> a checkpoint of ``--stage`` with the stage's default network (``chunked``: K=10, H_e=5),
trained a few steps (its rollouts mostly run to the horizon, which is what a benchmark wants:
many steps per episode).

Per repeat, in one process, interleaved so machine load hits both sides alike:
- gate: ``SimulationGate.run`` on N held-out seeds, no baseline: the one rollout path
  (``closed_loop.rollout``: chunk pipeline, executor, invariant monitor on the simulated clock,
  the task's phase tracker), SimEnv (projection, features, contact-force sampling), calibration
  bias, per-episode bookkeeping, the progress callback;
- raw: ``robosuite.make`` with the same arguments, reset + the same number of ``env.step`` calls
  per episode (replaying actions the gate sent), plus the same number of ``policy.predict_chunk``
  calls per episode as the gate made (scheduled requests and replans, from its artifact), on
  recorded observations (``reset()`` at each episode start).
The gate's CPU time is also split (``gate_cpu_split_s``) into ``SimEnv.step``, ``SimEnv.reset``,
``predict_chunk`` and the rest (the rollout path — pipeline, executor, invariant monitor, plant,
phase tracker — plus the gate's bookkeeping and env construction), so the overhead can be told
apart: SimEnv over raw robosuite is the simulator layer every gate shares, the rest is the
executor path. Overhead = gate / raw - 1: the median of the per-repeat ratios (each pair ran back to back, so
a load spike on a shared machine hits one pair, not one side), and the ratio of the totals —
in wall time, and in this process's CPU time (``time.process_time``; everything here runs on one
thread, so CPU time is the work done, whatever the other tenants of a shared machine do).

    python benchmarks/bench_gates.py [--stage bc|chunked] [--episodes 10] [--repeats 3] \
        [--data bench-data/gates] [--json]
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
POLICY = {"bc": {}, "chunked": {"chunk_size": 10, "n_action_steps": 5}}


def setup(data: Path, stage: str) -> tuple:
    from ilgate.workspace import find_workspace, init_workspace

    marker = data / f"checkpoint-{stage}.txt"
    if marker.exists():
        return find_workspace(data / "ws"), marker.read_text().strip()
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset
    from ilgate.sim.collect import collect
    from ilgate.train.loop import train

    ws = find_workspace(data / "ws") if (data / "ws").exists() else init_workspace(data / "ws")
    if not (data / "lift").exists():
        collect("lift", 12, 0, data / "lift", progress=False)
    release = freeze_dataset(ws, data / "lift")
    proc = freeze_processor(ws, release.release_id)
    ckpt = train(ws, stage, release.release_id, proc.processor_id, config={**TRAIN, "policy": POLICY[stage]},
                 seed=0, progress=False)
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


def record(ctx, inputs, seeds) -> tuple[list, list]:
    """Observations and sent actions of one gate-like episode, for the raw side to replay."""
    from ilgate.gates.closed_loop import rollout
    from ilgate.gates.timing import held_out_epochs, keys, timing_contract
    from ilgate.sim.envs import make_env

    card = inputs.release.task_card
    env = make_env(card.task, seeds[0], horizon=card.horizon)
    observations = []

    def send(tick, current, executed, plant):
        observations.append(current.obs)
        return executed.action

    ep = rollout(env, inputs.candidate, seeds[0], timing_contract(ctx, ctx.options), task_card=card,
                 state_key=keys(ctx)[0], epoch=(held_out_epochs(inputs.release) or [None])[0], send=send)
    env.close()
    return observations, [r.sent.astype("float64") for r in ep.records]


class Meter:
    """CPU time inside SimEnv.step, SimEnv.reset and the policy's predict_chunk (patched in place)."""

    def __init__(self, policy):
        from ilgate.sim import envs

        self.s = {"sim_env_step": 0.0, "sim_env_reset": 0.0, "policy": 0.0}
        for owner, name, key in (
            (envs.SimEnv, "step", "sim_env_step"),
            (envs.SimEnv, "reset", "sim_env_reset"),
            (policy, "predict_chunk", "policy"),
        ):
            setattr(owner, name, self._timed(getattr(owner, name), key))

    def _timed(self, fn, key):
        def timed(*args, **kwargs):
            c0 = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self.s[key] += time.process_time() - c0
        return timed

    def take(self) -> dict[str, float]:
        out, self.s = dict(self.s), dict.fromkeys(self.s, 0.0)
        return out


def raw(inputs, seeds, lengths, calls, observations, actions) -> tuple[float, float, float]:
    import robosuite

    from ilgate.sim import tasks

    card = inputs.release.task_card
    policy = inputs.candidate
    t0, c0 = time.perf_counter(), time.process_time()
    env = robosuite.make(card.env_name, robots="Panda", has_renderer=False, has_offscreen_renderer=False,
                         use_camera_obs=False, control_freq=tasks.FPS, horizon=10 * card.horizon,
                         ignore_done=True, hard_reset=False, seed=seeds[0])
    for n in lengths:  # each episode's length, one reset each (a reset draws the next placement)
        env.reset()
        for t in range(n):
            env.step(actions[t % len(actions)])
    env.close()
    t_env, c_env = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    for n in calls:
        policy.reset()
        for t in range(n):
            policy.predict_chunk([observations[t % len(observations)]])
    return t_env, time.perf_counter() - t0, c_env + time.process_time() - c0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", choices=sorted(POLICY), default="bc")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data", type=Path, default=Path("bench-data/gates"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import torch

    from ilgate.gates import GATES

    torch.set_num_threads(args.threads)
    ws, checkpoint = setup(args.data.absolute(), args.stage)
    scratch = args.data.absolute() / "scratch"
    inputs, ctx = gate_context(ws, checkpoint, args.episodes, scratch)
    observations, actions = record(ctx, inputs, ctx.seeds)
    meter = Meter(inputs.candidate)
    gate_s, env_s, policy_s, gate_cpu, raw_cpu, steps, n_calls, split = [], [], [], [], [], None, None, []
    for _ in range(args.repeats):
        meter.take()
        t0, c0 = time.perf_counter(), time.process_time()
        result = GATES["simulation"].run(ctx).result
        gate_s.append(time.perf_counter() - t0)
        gate_cpu.append(time.process_time() - c0)
        parts = meter.take()
        split.append({**parts, "rest": gate_cpu[-1] - sum(parts.values())})
        rows = json.loads((scratch / "artifacts/simulation/episodes.json").read_text())["candidate"]
        lengths = [r["length"] for r in rows]
        calls = [r["policy_calls"] for r in rows]
        steps, n_calls = sum(lengths), sum(calls)
        e, p, c = raw(inputs, ctx.seeds, lengths, calls, observations, actions)
        env_s.append(e)
        policy_s.append(p)
        raw_cpu.append(c)
    raw_s = [e + p for e, p in zip(env_s, policy_s, strict=True)]
    out = {
        "checkpoint": checkpoint,
        "stage": args.stage,
        "episodes": args.episodes,
        "steps": steps,
        "policy_calls": n_calls,
        "repeats": args.repeats,
        "torch_threads": args.threads,
        "success_rate": result.metrics["success_rate"],
        "gate_s": gate_s,
        "raw_env_s": env_s,
        "policy_s": policy_s,
        "gate_steps_per_s": steps / statistics.median(gate_s),
        "raw_env_steps_per_s": steps / statistics.median(env_s),
        "policy_ms_per_call": 1000 * statistics.median(policy_s) / n_calls,
        "overhead_pct_median": 100
        * (statistics.median(g / r for g, r in zip(gate_s, raw_s, strict=True)) - 1),
        "overhead_pct_total": 100 * (sum(gate_s) / sum(raw_s) - 1),
        "overhead_pct_min": 100 * (min(gate_s) / min(raw_s) - 1),
        "gate_cpu_s": gate_cpu,
        "raw_cpu_s": raw_cpu,
        "cpu_overhead_pct_median": 100
        * (statistics.median(g / r for g, r in zip(gate_cpu, raw_cpu, strict=True)) - 1),
        "cpu_overhead_pct_total": 100 * (sum(gate_cpu) / sum(raw_cpu) - 1),
        "gate_cpu_split_s": {k: statistics.median(x[k] for x in split) for k in split[0]},
        "rest_ms_per_step": 1000 * statistics.median(x["rest"] for x in split) / steps,
        "rest_pct_of_raw_cpu": 100
        * statistics.median(x["rest"] / r for x, r in zip(split, raw_cpu, strict=True)),
        "target_pct": 10.0,
    }
    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        print(f"simulation gate (executor path), {args.stage}, {args.episodes} episodes, {steps} steps, "
              f"{n_calls} policy calls, {args.repeats} repeats (torch threads {args.threads})")
        print(f"  gate          {statistics.median(gate_s):7.2f} s  ({out['gate_steps_per_s']:.0f} steps/s)")
        print(
            f"  raw robosuite {statistics.median(env_s):7.2f} s  ({out['raw_env_steps_per_s']:.0f} steps/s)"
        )
        print(
            f"  policy calls  {statistics.median(policy_s):7.2f} s  ({out['policy_ms_per_call']:.2f} ms/call)"
        )
        print(
            f"  overhead      {out['overhead_pct_median']:+.1f} % (median of pairs), "
            f"{out['overhead_pct_total']:+.1f} % (totals), {out['overhead_pct_min']:+.1f} % (min vs min) "
            "wall; "
            f"{out['cpu_overhead_pct_median']:+.1f} % (median), {out['cpu_overhead_pct_total']:+.1f} % "
            "(totals) "
            "CPU time; target <= +10 %"
        )
        sp = out["gate_cpu_split_s"]
        print(
            f"  gate CPU      SimEnv.step {sp['sim_env_step']:.2f} s, SimEnv.reset "
            f"{sp['sim_env_reset']:.2f} s, "
            f"policy {sp['policy']:.2f} s, rest {sp['rest']:.2f} s ({out['rest_ms_per_step']:.2f} ms/step, "
            f"{out['rest_pct_of_raw_cpu']:.1f} % of raw CPU: rollout path + bookkeeping)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
