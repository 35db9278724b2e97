"""What gate efficacy costs: its wall time against one plain `gate run` of the same checkpoint.

    .venv/bin/python benchmarks/bench_efficacy.py [--workspace DIR --checkpoint ID]
        [--gates FILE] [--episodes N] [--paired] [--reseeds R] [--json OUT]

Both commands run through the real CLI (a subprocess each, so model loading is counted in both),
on the same checkpoint, gate file and episodes: ``gate run --keep-going`` (every gate, report and
decision written) and ``gate efficacy`` (the clean arm plus every perturbation, graded families
stopping at the first severity their owner catches). The ratio is about the number of gate-file
runs efficacy makes (printed beside it), less the report rendering a plain run does and efficacy
does not. Without ``--workspace`` it builds the tests' tiny world (tests/gates/timing_world: six
Lift episodes, a 20-step chunked checkpoint) and uses the efficacy test's tiny gate file.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.*


def _timed(args: list[str], cwd: Path) -> tuple[float, dict]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "ilgate", *args, "--json"], cwd=cwd, stdout=subprocess.PIPE,
                          text=True, env={**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"})
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 3):
        sys.exit(f"ilgate {' '.join(args)} exited {proc.returncode}")
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    return wall, json.loads(lines[-1]) if lines else {}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", type=Path, help="an ilgate workspace holding --checkpoint")
    ap.add_argument("--checkpoint")
    ap.add_argument("--gates", type=Path, help="gate file (default: the workspace's, or the tiny one)")
    ap.add_argument("--episodes", type=int)
    ap.add_argument("--paired", action="store_true", help="gate efficacy --paired (change bounds tested)")
    ap.add_argument("--reseeds", type=int, default=0, help="gate efficacy --reseeds R (false rejects)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.workspace is None:
        from tests.efficacy.test_efficacy import TINY
        from tests.gates.timing_world import world

        w = world()
        root, checkpoint = Path(w.ws.root), w.chunked.manifest.checkpoint_id
        gates = Path(tempfile.mkdtemp(prefix="bench-efficacy-")) / "tiny.toml"
        gates.write_text(TINY)
    else:
        root, checkpoint, gates = args.workspace.resolve(), args.checkpoint, args.gates
    common = ["--checkpoint", checkpoint, *(["--gates", str(gates)] if gates else []),
              *(["--episodes", str(args.episodes)] if args.episodes else [])]
    plain_s, _ = _timed(["gate", "run", "--keep-going", *common], root)
    efficacy_s, rec = _timed(["gate", "efficacy", *common, *(["--paired"] if args.paired else []),
                              "--reseeds", str(args.reseeds)], root)
    runs = 1 + len(rec.get("perturbations", [])) + args.reseeds
    out = {
        "checkpoint": checkpoint,
        "gate_file": str(gates or "workspace default"),
        "episodes": args.episodes,
        "gate_run_s": round(plain_s, 1),
        "efficacy_s": round(efficacy_s, 1),
        "ratio": round(efficacy_s / plain_s, 2),
        "gate_file_runs": runs,
        "ratio_per_gate_file_run": round(efficacy_s / plain_s / runs, 3),
        "paired": args.paired,
        "reseeds": args.reseeds,
        "efficacy_wall_s": rec.get("wall_s"),
        "efficacy_report": rec.get("report_path"),
    }
    print(json.dumps(out, indent=2))
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
