"""How fast `ilgate` starts: CPU seconds of `ilgate --help`, `gate check --help` and a real
`gate check`, against the bare `python -c "import typer, rich"` the command line is built on.

    .venv/bin/python benchmarks/bench_startup.py [--repeats 7] [--json OUT]

Each command runs as a child process (the console script next to this interpreter, so
``PYTHONPATH=<other checkout>/src`` measures another version of the code); its CPU time is the
child's user + sys from ``os.wait4``, steadier than wall time on a shared machine. The commands
are interleaved, one of each per repeat, and the median is reported. The decision checked is a
real signed one, made in a temporary workspace by the runner with the scripted gates of
tests/gates/fakes (the parent's imports do not count: only the children are measured).

Targets: `ilgate --help` <= 2x the bare typer + rich import; the whole `gate check
--trusted-keys` of a signed decision <= 1.5 s CPU. Exit 1 if one is missed. A second peer, the
`--help` of a two-command Typer app with Typer's default rich help, shows what that rendering
costs (it imports rich.markdown, markdown_it and pygments): ilgate prints click's plain help and
usage errors instead (ilgate.cli.MARKUP), which is what brings `--help` under the target.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.gates.fakes

from tests.gates.fakes import ladder_text, make_inputs, make_workspace, registry  # noqa: E402

from ilgate.gates.runner import run_gates  # noqa: E402
from ilgate.signing import generate_key, load_signing_key, write_trusted_keys  # noqa: E402

HELP_LIMIT = 2.0  # x the bare typer + rich import
CHECK_LIMIT_S = 1.5  # CPU seconds for the whole gate check
PEER = "python -c 'import typer, rich'"
TYPER_HELP = "a two-command Typer app --help"
TYPER_APP = """import typer
app = typer.Typer()
@app.command()
def one(n: int = 1):
    "One."
@app.command()
def two(path: str = "."):
    "Two."
app(["--help"])
"""


def _run(argv: list[str], cwd: Path, env: dict[str, str]) -> tuple[float, float, int]:
    """(CPU s, wall s, exit code) of one child."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here: Popen must not wait again
    return usage.ru_utime + usage.ru_stime, wall, proc.returncode


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    ilgate = str(Path(sys.executable).with_name("ilgate"))
    env = {k: v for k, v in os.environ.items() if not k.startswith("ILGATE_")}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ws = make_workspace(tmp / "ws")
        write_trusted_keys(tmp / "trusted.json", [generate_key(tmp / "keys" / "ci.pem")])
        reg = registry()
        out = run_gates(make_inputs(ws, ladder_text(), reg), registry=reg,
                        signing_key=load_signing_key(tmp / "keys" / "ci.pem"))
        commands = {
            PEER: [sys.executable, "-c", "import typer, rich"],
            TYPER_HELP: [sys.executable, "-c", TYPER_APP],
            "ilgate --help": [ilgate, "--help"],
            "ilgate gate check --help": [ilgate, "gate", "check", "--help"],
            "ilgate gate check DECISION --trusted-keys": [ilgate, "gate", "check", str(out.decision_path),
                                                          "--trusted-keys", str(tmp / "trusted.json")],
        }
        times: dict[str, list[tuple[float, float]]] = {name: [] for name in commands}
        for _ in range(args.repeats):
            for name, argv in commands.items():
                cpu, wall, code = _run(argv, ws.root, env)
                if code != 0:
                    raise SystemExit(f"{name} exited {code}")
                times[name].append((cpu, wall))
    result = {name: {"cpu_s": statistics.median(c for c, _ in runs),
                     "wall_s": statistics.median(w for _, w in runs)} for name, runs in times.items()}
    peer, typer_help = result[PEER]["cpu_s"], result[TYPER_HELP]["cpu_s"]
    print(f"{'command':<44} {'CPU s':>7} {'wall s':>7} {'CPU / peer':>11}   (median of {args.repeats})")
    for name, r in result.items():
        r["ratio"] = r["cpu_s"] / peer
        print(f"{name:<44} {r['cpu_s']:7.3f} {r['wall_s']:7.3f} {r['ratio']:10.2f}x")
    print(f"ilgate --help / {TYPER_HELP}: {result['ilgate --help']['cpu_s'] / typer_help:.2f}x")
    help_ratio = result["ilgate --help"]["ratio"]
    missed = ([f"ilgate --help: {help_ratio:.2f}x the typer + rich import > {HELP_LIMIT}x"]
              if help_ratio > HELP_LIMIT else [])
    check = result["ilgate gate check DECISION --trusted-keys"]["cpu_s"]
    if check > CHECK_LIMIT_S:
        missed.append(f"gate check: {check:.3f} s CPU > {CHECK_LIMIT_S} s")
    print(f"targets: --help <= {HELP_LIMIT}x the typer + rich import, gate check <= {CHECK_LIMIT_S} s CPU: "
          + ("missed: " + "; ".join(missed) if missed else "met"))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
