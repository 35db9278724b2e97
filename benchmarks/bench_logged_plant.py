"""delay_drop on the logged plant against delay_drop in robosuite: wall and CPU time per control tick
(issue 20: a promotion path without a simulator).

Setup (once, cached under --data): ``--collect`` scripted Lift episodes -> release -> processor -> a
chunked checkpoint (K=10, H_e=5) trained a few steps. Both sides run the gate file's default fault
grid (latency [0, 2, 4, 8] x drop [0, 0.25]) on the same checkpoint and the same number of episodes
per profile (``--episodes``; the logged side takes the first N test episodes, the simulated side N
held-out seeds), measure_latency off. Per repeat, in one process, interleaved so machine load hits
both sides alike: ``DelayDropGate.run`` with ``plant = "logged"``, then with ``plant = "sim"``.
Cost per tick = the gate's time / its ``ticks_checked``; the ratio is sim / logged per repeat (the
median is printed) and of the totals. ``predict_chunk`` calls are counted on both sides: the logged
plant predicts each episode's chunks once for all its profiles (the stream does not depend on the
actions), the simulated one per profile; a third side, ``logged_unshared``, runs the logged plant with
that sharing turned off (every request predicts), to tell the plant's cost from the sharing's gain.

    python benchmarks/bench_logged_plant.py [--episodes 2] [--repeats 3] [--collect 30] \
        [--data bench-data/logged] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("MUJOCO_GL", "egl")

TRAIN = {"train": {"steps": 20, "batch_size": 16, "val_every": 10}, "policy": {"chunk_size": 10,
                                                                               "n_action_steps": 5}}


def setup(data: Path, collect_n: int) -> tuple:
    from ilgate.workspace import find_workspace, init_workspace

    marker = data / "checkpoint.txt"
    if marker.exists():
        return find_workspace(data / "ws"), marker.read_text().strip()
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset
    from ilgate.sim.collect import collect
    from ilgate.train.loop import train

    ws = find_workspace(data / "ws") if (data / "ws").exists() else init_workspace(data / "ws")
    if not (data / "lift").exists():
        collect("lift", collect_n, 0, data / "lift", progress=False)
    release = freeze_dataset(ws, data / "lift")
    proc = freeze_processor(ws, release.release_id)
    ckpt = train(ws, "chunked", release.release_id, proc.processor_id, config=TRAIN, seed=0, progress=False)
    marker.write_text(ckpt.checkpoint_id)
    return ws, ckpt.checkpoint_id


def context(ws, inputs, plant: str, episodes: int, scratch: Path):
    from ilgate.gates import GATES
    from ilgate.gates.base import GateConfig, RunContext
    from ilgate.gates.runner import held_out_seeds

    opts = GATES["delay_drop"].Options(plant=plant, episodes=episodes, test_episodes=episodes,
                                       measure_latency=False)
    cfg = GateConfig(name="delay_drop", owner="client/server contract", options=opts)
    seeds = held_out_seeds(inputs.release, opts.seed, episodes)
    out = scratch / plant
    return RunContext(workspace=ws, candidate=inputs.candidate, baseline=None, release=inputs.release,
                      release_path=inputs.release_path, processor=inputs.processor, config=cfg, seeds=seeds,
                      episodes=episodes, artifacts_dir=out / "artifacts/delay_drop", report_dir=out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--collect", type=int, default=30)
    ap.add_argument("--data", type=Path, default=Path("bench-data/logged"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    import torch

    from ilgate.gates import GATES
    from ilgate.gates.runner import load_inputs

    torch.set_num_threads(1)
    ws, checkpoint = setup(args.data.absolute(), args.collect)
    inputs = load_inputs(ws, checkpoint)
    n_test = len(inputs.release.split_episodes("test"))
    if n_test < args.episodes:
        raise SystemExit(f"the release holds {n_test} test episodes, fewer than --episodes {args.episodes}; "
                         "collect more (--collect, with a fresh --data)")
    calls = {"n": 0}
    real = inputs.candidate.predict_chunk

    def counted(history):
        calls["n"] += 1
        return real(history)

    inputs.candidate.predict_chunk = counted  # type: ignore[method-assign]
    scratch = args.data.absolute() / "scratch"
    import ilgate.gates.logged_delay_drop as logged_delay_drop

    shared = logged_delay_drop.EpisodeChunks

    class Unshared(shared):  # type: ignore[misc,valid-type]
        def __call__(self, history):
            return self._predict(history)

    sides = {p: context(ws, inputs, p, args.episodes, scratch) for p in ("logged", "sim")}
    sides["logged_unshared"] = context(ws, inputs, "logged", args.episodes, scratch / "unshared")
    per: dict[str, dict[str, list[float]]] = {p: {k: [] for k in ("wall", "cpu", "ticks", "calls")}
                                              for p in sides}
    gate = GATES["delay_drop"]
    for _ in range(args.repeats):
        for plant, ctx in sides.items():
            calls["n"] = 0
            logged_delay_drop.EpisodeChunks = Unshared if plant == "logged_unshared" else shared
            t0, c0 = time.perf_counter(), time.process_time()
            r = gate.run(ctx)
            per[plant]["wall"].append(time.perf_counter() - t0)
            per[plant]["cpu"].append(time.process_time() - c0)
            per[plant]["ticks"].append(r.metrics["ticks_checked"])
            per[plant]["calls"].append(calls["n"])
    tick = {p: [w / t for w, t in zip(v["wall"], v["ticks"], strict=True)] for p, v in per.items()}
    cpu_tick = {p: [c / t for c, t in zip(v["cpu"], v["ticks"], strict=True)] for p, v in per.items()}
    out = {
        "episodes_per_profile": args.episodes, "profiles": 8, "repeats": args.repeats,
        "ticks_checked": {p: v["ticks"][0] for p, v in per.items()},
        "predict_chunk_calls": {p: v["calls"][0] for p, v in per.items()},
        "wall_s": {p: v["wall"] for p, v in per.items()},
        "wall_ms_per_tick_median": {p: 1000 * statistics.median(v) for p, v in tick.items()},
        "cpu_ms_per_tick_median": {p: 1000 * statistics.median(v) for p, v in cpu_tick.items()},
        "sim_over_logged_per_tick_median": statistics.median(
            s / lg for s, lg in zip(tick["sim"], tick["logged"], strict=True)),
        "sim_over_logged_per_tick_totals": (sum(per["sim"]["wall"]) / sum(per["sim"]["ticks"]))
        / (sum(per["logged"]["wall"]) / sum(per["logged"]["ticks"])),
        "sim_over_logged_cpu_per_tick_median": statistics.median(
            s / lg for s, lg in zip(cpu_tick["sim"], cpu_tick["logged"], strict=True)),
        "sim_over_logged_unshared_per_tick_median": statistics.median(
            s / lg for s, lg in zip(tick["sim"], tick["logged_unshared"], strict=True)),
    }
    if args.json:
        print(json.dumps(out, indent=2, sort_keys=True))
    else:
        for p in sides:
            print(f"{p:6s}: {out['ticks_checked'][p]} ticks, "
                  f"{out['predict_chunk_calls'][p]} predict_chunk calls, "
                  f"{out['wall_ms_per_tick_median'][p]:.3f} ms/tick wall, "
                  f"{out['cpu_ms_per_tick_median'][p]:.3f} ms/tick CPU (median of {args.repeats})")
        print(f"sim / logged per tick: {out['sim_over_logged_per_tick_median']:.1f}x (median of pairs), "
              f"{out['sim_over_logged_per_tick_totals']:.1f}x (totals), "
              f"{out['sim_over_logged_cpu_per_tick_median']:.1f}x CPU; without chunk sharing "
              f"{out['sim_over_logged_unshared_per_tick_median']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
