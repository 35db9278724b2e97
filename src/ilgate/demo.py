"""`make demo`: the main job on the embedded default, from nothing, through the real CLI.

Collect Lift and Square in robosuite with the scripted experts, freeze each into a release,
freeze its processor, run the ladder (bc → chunked → act → latent_forecast) through the
ordered gates, check the decisions as a CI job would, and print where the evidence is.
Sizes are small but real so it fits in 15 minutes on 2 cores; the full-size run is
`ilgate ladder run … --steps 3000 --seeds 3 --episodes 100` (README).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from rich.console import Console

from ilgate.fsio import loads_json
from ilgate.gates.config import load_gate_file
from ilgate.ladder.presets import DEFAULT_STAGES
from ilgate.statistics import VALUE_ALPHA, episodes_for

ROOT = Path.cwd()
DATA = ROOT / "demo-data"


def _env(name: str, default: int) -> int:
    return int(os.environ.get(f"ILGATE_DEMO_{name}", default))


# task -> what the demo runs on it. Lift climbs the whole ladder (four rungs, one seed);
# Square — six times longer per episode — runs plain BC through every gate, as issue 3's
# spine requires. The full-size commands are in the README.
PLAN = {
    "lift": {"episodes": _env("LIFT_EPISODES", 45), "stages": os.environ.get(
        "ILGATE_DEMO_LIFT_STAGES", ",".join(DEFAULT_STAGES)), "steps": _env("STEPS", 1000)},
    "square": {"episodes": _env("SQUARE_EPISODES", 30), "stages": os.environ.get(
        "ILGATE_DEMO_SQUARE_STAGES", "bc"), "steps": _env("STEPS", 1000)},
}
# The simulation gate bounds the exact lower bound of success (success_rate.ci_low >= 0.5 in the
# default gate file), so its episodes are sized to show it: the n from which a policy of true
# success EXPECT clears the bound with 80 % probability (statistics.episodes_for), at the level a
# ladder's own run has (alpha / its rungs). Fewer, and a good checkpoint is refused for want of
# evidence. Square's bc is not expected near the bound at
# demo size (FACTS: 0.10-0.22 for chunked at 4,000 steps), so it keeps a cheap count.
EXPECT = float(os.environ.get("ILGATE_DEMO_EXPECT", 0.8))
POWER = 0.8
SQUARE_GATE_EPISODES = _env("SQUARE_GATE_EPISODES", 10)
# Square then gets one DAgger round on its rung (ilgate dagger): the policy's own states labelled
# by the scripted expert, a child release, a retrained checkpoint, the gates against the rung on
# the same seeds; the summary prints the paired success gain. 0 skips it.
SQUARE_DAGGER_EPISODES = _env("SQUARE_DAGGER_EPISODES", 10)
# Rollout workers for the ladder's gates and DAgger (ILGATE_DEMO_WORKERS; default: ilgate's own,
# every available core). `ILGATE_DEMO_WORKERS=1 make demo` is the one-core run the README's
# before/after figure compares with.
WORKERS = ["--workers", os.environ["ILGATE_DEMO_WORKERS"]] if os.environ.get("ILGATE_DEMO_WORKERS") else []
console = Console()
WALL: dict[str, float] = {}  # command -> wall seconds, summed over tasks


def gate_episodes(gate_file: Path) -> int:
    """Rollouts per arm that let a policy of true success EXPECT show the gate file's ci_low bound."""
    if "ILGATE_DEMO_GATE_EPISODES" in os.environ:
        return _env("GATE_EPISODES", 0)
    sim = load_gate_file(gate_file).gate("simulation")
    bounds = [t.lower for t in sim.thresholds if t.metric == "success_rate.ci_low" and t.lower is not None]
    # The ladder's own runs share the value bound's level among its rungs (ilgate.ladder.gain).
    rungs = len(PLAN["lift"]["stages"].split(","))
    return (episodes_for(max(bounds), EXPECT, POWER, alpha=VALUE_ALPHA / rungs) if bounds
            else sim.options.episodes)


def ilgate(*args: str, ok=(0,)) -> dict:
    """Run one ilgate command as a user would; return its --json payload."""
    cmd = [sys.executable, "-m", "ilgate", *args, "--json"]
    console.print(f"[bold cyan]$ ilgate {' '.join(args)}[/]")
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    took = time.monotonic() - t0
    name = " ".join(args[:2]) if args[0] in ("ladder", "gate") else args[0]
    WALL[name] = WALL.get(name, 0.0) + took
    console.print(f"[dim]  ({took:.0f} s)[/]")
    if proc.returncode not in ok:
        console.print(f"[red]ilgate {args[0]} exited {proc.returncode}[/]")
        sys.exit(proc.returncode)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    return loads_json(lines[-1]) if lines else {}


def _dagger_line(out: dict) -> str:
    """One DAgger round in words: success before and after on the same seeds, the paired gain."""
    path = Path(out.get("report_path", ""))
    if not out.get("rounds") or not path.is_file():
        return "no round ran"
    rec = loads_json(path.read_bytes())["rounds"][0]
    s, gain = rec["signals"], rec.get("gain")
    before, after = s.get("success_rate_baseline"), s.get("success_rate")
    text = (
        f"{rec['release_id']} (child of {rec['parent_release_id']}) -> {rec['checkpoint_id']}: success "
        f"{before if before is None else f'{before:.2f}'} -> {after if after is None else f'{after:.2f}'} "
        "on the same seeds"
    )
    if gain:
        lower = gain.get("gain_lower")
        text += (f", paired gain {gain['gain']:+.2f} (95 % lower bound {lower:+.2f}"
                 f"{'' if lower is None or lower <= 0 else ': a measured improvement'}"
                 f"{'; not shown above zero at this size' if lower is not None and lower <= 0 else ''})")
    return text + f"; decision {rec['decision']}; stop signals: {'; '.join(s['reasons']) or 'none'}"


def main() -> None:
    start = time.monotonic()
    ilgate("init")
    episodes = {"lift": gate_episodes(ROOT / "gates" / "ladder.toml"), "square": SQUARE_GATE_EPISODES}
    console.print(f"simulation episodes per arm: {episodes} (Lift sized for true success {EXPECT:g} to show "
                  f"the gate file's ci_low bound with {POWER:.0%} power)")
    summary = {}
    for task, plan in PLAN.items():
        out = DATA / task
        shutil.rmtree(out, ignore_errors=True)
        collected = ilgate("collect", "--task", task, "--episodes", str(plan["episodes"]), "--seed", "0",
                           "--out", str(out))
        release = ilgate("freeze-dataset", str(out))["release_id"]
        ilgate("verify", release)
        processor = ilgate("freeze-processor", "--release", release)["processor_id"]
        ladder = ilgate(
            "ladder",
            "run",
            "--release",
            release,
            "--processor",
            processor,
            "--seeds",
            "1",
            "--stages",
            plan["stages"],
            "--steps",
            str(plan["steps"]),
            "--episodes",
            str(episodes[task]),
            *WORKERS,
            ok=(0, 3),
        )
        decision = ladder.get("decision_path")
        check = None
        if decision:
            check = subprocess.run([sys.executable, "-m", "ilgate", "gate", "check", decision, "--junit",
                                    str(ROOT / "reports" / f"junit-{task}.xml")], cwd=ROOT).returncode
        summary[task] = {"collected": collected, "release": release, "processor": processor,
                         "ladder": ladder, "gate_check_exit": check}
        if task == "square" and SQUARE_DAGGER_EPISODES and ladder.get("rungs"):
            rung = ladder["rungs"][0]["representative"]
            summary[task]["dagger"] = ilgate(
                "dagger",
                "--checkpoint",
                rung,
                "--rounds",
                "1",
                "--episodes",
                str(SQUARE_DAGGER_EPISODES),
                "--gate-episodes",
                str(episodes[task]),
                *WORKERS,
            )
    subprocess.run([sys.executable, "-m", "ilgate", "ladder", "status"], cwd=ROOT)
    console.rule("demo finished")
    for task, s in summary.items():
        lad = s["ladder"]
        console.print(f"[bold]{task}[/]: release {s['release']}, promoted rung: {lad.get('approved_stage')}")
        console.print(f"  verdict: {lad.get('verdict')}")
        console.print(f"  ladder report: {lad.get('report_path')}")
        console.print(f"  gate report (HTML): {lad.get('html_path')}")
        console.print(f"  decision: {lad.get('decision_path')} (gate check exit {s['gate_check_exit']})")
        if s.get("dagger"):
            console.print(f"  DAgger: {_dagger_line(s['dagger'])}")
    console.print("wall time by command: " + ", ".join(f"{k} {v:.0f} s" for k, v in WALL.items()))
    console.print(f"wall time {time.monotonic() - start:.0f} s")


if __name__ == "__main__":
    main()
