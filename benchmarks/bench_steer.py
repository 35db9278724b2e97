"""What deploy-time steering (seed 002, `ilgate steer`) costs per decision against its base policy.

    python benchmarks/bench_steer.py [--ks 1,4,8,16,32,64] [--calls 100] [--json]

One synthetic release (``write_ilgate_dataset``, 24 episodes); a chunked base (its default width,
K = 10, H_e = 5), a world model and a value model at their defaults, each trained one step (the
cost does not depend on the weights); then one steered checkpoint per K (K - 1 noise-perturbed
copies of the base's chunk, plus the 8 primitives), loaded as a gate loads it. Timed, one thread,
interleaved in blocks so a busy core slows every arm alike:

- a decision: ``predict_chunk`` on one observation, base and each steered checkpoint (p50, p95);
  the ratio steered / base at each K;
- the world model's rollout: T = 10 imagined steps for a batch of C candidates, per candidate,
  at C = 1 and at each K's C (the batching is what keeps large K affordable).

The control period of ilgate's tasks is 50 ms (20 Hz); the note sets the p95s against it.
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

from ilgate.policies.checkpoint import load_checkpoint  # noqa: E402
from ilgate.processor import freeze_processor  # noqa: E402
from ilgate.release.frames import read_frames  # noqa: E402
from ilgate.release.freeze import freeze_dataset, load_release  # noqa: E402
from ilgate.release.synthetic import write_ilgate_dataset  # noqa: E402
from ilgate.train.loop import train  # noqa: E402
from ilgate.train.steer import steer  # noqa: E402
from ilgate.workspace import init_workspace  # noqa: E402

PERIOD_S = 0.05


def p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ks", default="1,4,8,16,32,64")
    ap.add_argument("--calls", type=int, default=100)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    ks = [int(k) for k in args.ks.split(",")]
    tmp = Path(tempfile.mkdtemp(prefix="bench_steer_"))
    ws = init_workspace(tmp / "ws")
    rel = freeze_dataset(ws, write_ilgate_dataset(tmp / "src", n_episodes=24))
    proc = freeze_processor(ws, rel.release_id)
    ids = (rel.release_id, proc.processor_id)
    one = {"train": {"steps": 1, "batch_size": 8}}
    base = train(ws, "chunked", *ids, config=one, progress=False)
    wm = train(ws, "world_model", *ids, config=one, progress=False)
    value = train(ws, "value", *ids, config=one, progress=False)
    release, root = load_release(ws, rel.release_id)
    test = read_frames(root, list(proc.observation_keys), release.split_episodes("test")[:1])
    obs = [{k: test.columns[k][t] for k in proc.observation_keys} for t in range(8)]
    torch.set_num_threads(1)
    arms = {"base": load_checkpoint(ws, base.checkpoint_id)}
    for k in ks:
        m = steer(
            ws,
            base.checkpoint_id,
            wm.checkpoint_id,
            value.checkpoint_id,
            candidates=k,
            noise_scale=None if k == 1 else 0.3,
        )
        arms[f"K={k}"] = load_checkpoint(ws, m.checkpoint_id)
    n_prims = len(arms[f"K={ks[0]}"].manifest.policy_config["primitive_set"])
    times: dict[str, list[float]] = {a: [] for a in arms}
    for _ in range(args.calls):
        for name, pol in arms.items():
            pol.reset()
            t0 = time.perf_counter()
            pol.predict_chunk(obs)
            times[name].append(time.perf_counter() - t0)
    world = arms[f"K={ks[0]}"].policy.world
    now = world.observations(obs[-1:])
    horizon = world.cfg.horizon
    imagine: dict[int, list[float]] = {}
    for c in sorted({1, *(k + n_prims for k in ks)}):
        acts = torch.zeros(c, horizon, world.cfg.action_dim)
        imagine[c] = []
        for _ in range(args.calls):
            t0 = time.perf_counter()
            world.imagine(now.expand(c, -1), acts)
            imagine[c].append((time.perf_counter() - t0) / c)
    base_p50 = statistics.median(times["base"])
    rows = {
        name: {
            "candidates": None if name == "base" else int(name[2:]) + n_prims,
            "p50_ms": 1e3 * statistics.median(t),
            "p95_ms": 1e3 * p(t, 95),
            "ratio_p50": statistics.median(t) / base_p50,
            "p95_over_period": p(t, 95) / PERIOD_S,
        }
        for name, t in times.items()
    }
    per_candidate = {c: {"p50_ms": 1e3 * statistics.median(v)} for c, v in imagine.items()}
    out = {
        "primitives": n_prims,
        "horizon": horizon,
        "calls": args.calls,
        "decision": rows,
        "world_model_per_candidate": per_candidate,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(
        f"one thread; {n_prims} primitives; T = {horizon}; {args.calls} calls; "
        f"control period {PERIOD_S * 1e3:g} ms"
    )
    for name, r in rows.items():
        c = "" if r["candidates"] is None else f"C={r['candidates']:3d}"
        print(
            f"  {name:6s} {c:6s} p50 {r['p50_ms']:7.2f} ms  p95 {r['p95_ms']:7.2f} ms  "
            f"x{r['ratio_p50']:5.1f} base  p95 = {r['p95_over_period']:.0%} of the period"
        )
    for c, r in per_candidate.items():
        print(f"  world model, batch of {c:3d}: {r['p50_ms']:.3f} ms per candidate (T = {horizon} steps)")


if __name__ == "__main__":
    main()
