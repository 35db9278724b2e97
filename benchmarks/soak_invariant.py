"""Soak the hard invariant: no executed action from an expired or rejected chunk, over >= 10,000
random fault schedules (the unit suite's property test runs a few hundred).

    .venv/bin/python benchmarks/soak_invariant.py [--n 10000] [--seed 0] [--ticks 80] [--json OUT]

Each schedule draws a fault profile (control rate, request rate, observation delay, latency model,
transport, jitter, drop/reorder/duplicate, serial server), an executor contract (max-age cap,
state threshold, aggregation on/off and lambda, deadline, action bound, per-phase fallback), a
chunk stamp (max_age, replace/aggregate, eligibility, H_e), a plant script (phase changes, state
kicks), operator takeovers and a sometimes-NaN policy; the InvariantMonitor checks every tick.
Prints the count, the failures (each schedule as JSON, to replay with run_schedule) and what the
schedules exercised. Exit status 1 when any schedule fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter

import numpy as np

from ilgate.runtime.testing import random_schedule, run_schedule


def soak(n: int, seed: int, n_ticks: int) -> dict:
    rng = np.random.default_rng(seed)
    failures, seen = [], Counter()
    ticks = 0
    t0 = time.perf_counter()
    for i in range(n):
        schedule = random_schedule(rng, n_ticks=n_ticks)
        r = run_schedule(schedule)
        ticks += r.ticks
        m = r.metrics
        for reason, count in m.rejected.items():
            seen[f"rejected:{reason}"] += count
        for reason, count in m.dropped.items():
            seen[f"dropped:{reason}"] += count
        seen.update(
            aggregate_ticks=m.aggregate_ticks,
            chunk_ticks=m.chunk_ticks,
            underrun_ticks=m.underrun_ticks,
            withheld_ticks=m.withheld_ticks,
            replaced=m.replaced,
            purged=m.purged_chunks,
            exhausted=m.exhausted,
            deadline_misses=m.deadline_misses,
        )
        if r.violations:
            failures.append({"index": i, "schedule": schedule.to_dict(), "violations": r.violations[:5]})
    return {"schedules": n, "seed": seed, "ticks_checked": ticks, "failures": len(failures),
            "seconds": round(time.perf_counter() - t0, 1), "exercised": dict(sorted(seen.items())),
            "failing": failures[:20]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000, help="random schedules to try")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ticks", type=int, default=80, help="control ticks per schedule")
    ap.add_argument("--json", type=str, default=None, help="also write the summary here")
    args = ap.parse_args(argv)
    out = soak(args.n, args.seed, args.ticks)
    print(f"soak_invariant: {out['schedules']} schedules, {out['ticks_checked']} ticks checked, "
          f"{out['failures']} failures, {out['seconds']} s (seed {out['seed']})")
    for key, count in out["exercised"].items():
        print(f"  {key:<28} {count}")
    for f in out["failing"]:
        print(json.dumps(f, sort_keys=True))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, sort_keys=True, indent=2)
    return 1 if out["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
