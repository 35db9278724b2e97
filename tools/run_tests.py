"""`make test`: the suite as two pytest processes over disjoint halves of tests/, one per core.

The suite is single-threaded (one core at ~80 % while the other idles), and the machine it must
pass on has two. Each shard gets its own --basetemp, so neither sweeps the other's temporary
folders; each writes its output to a log, printed whole when the shard fails and summarised
when it passes. Exit status: non-zero when any shard failed. Extra arguments go to both pytests.

The halves are by folder, balanced on measured wall time (the shard times are printed: rebalance
SHARDS when one grows). A test module that appears in no shard is an error, so a new folder is
never silently left out.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHARDS = (
    ("gates", ["tests/gates", "tests/efficacy", "tests/report", "tests/cli", "tests/tracking"]),
    ("rest", ["tests/ladder", "tests/policies", "tests/release", "tests/runtime", "tests/sim", "tests/study",
              "tests/train", "tests/test_*.py"]),
)


def expand(paths: list[str]) -> list[str]:
    out: list[str] = []
    for p in paths:
        out += sorted(str(q.relative_to(ROOT)) for q in ROOT.glob(p)) if "*" in p else [p]
    return out


def check_coverage() -> None:
    """Every test module belongs to exactly one shard."""
    covered = [ROOT / p for _, paths in SHARDS for p in expand(paths)]
    modules = sorted(ROOT.glob("tests/**/test_*.py"))
    missing = [m for m in modules if not any(m == c or c in m.parents for c in covered)]
    if missing:
        sys.exit(f"Error: tools/run_tests.py: test modules in no shard: {', '.join(map(str, missing))}")


def main(extra: list[str]) -> int:
    check_coverage()
    tmp = Path(tempfile.mkdtemp(prefix="ilgate-tests-"))
    procs = []
    for name, paths in SHARDS:
        log = tmp / f"{name}.log"
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--basetemp={tmp / name}",
               *extra, *expand(paths)]
        procs.append((name, log, time.perf_counter(), subprocess.Popen(
            cmd, cwd=ROOT, stdout=log.open("w"), stderr=subprocess.STDOUT)))
    failed = []
    for name, log, t0, proc in procs:
        code = proc.wait()
        text = log.read_text(errors="replace")
        summary = text.strip().splitlines()[-1] if text.strip() else "(no output)"
        print(f"shard {name}: {summary} [{time.perf_counter() - t0:.0f} s wall]", flush=True)
        if code != 0:
            failed.append((name, text))
    for name, text in failed:
        print(f"\n===== shard {name} output =====\n{text}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
