"""SIGKILL harness: kill `freeze-dataset`, `train` and `gate run` at random points, then check that
what they leave behind parses and verifies and that a rerun gives the uninterrupted result.

    python benchmarks/bench_sigkill.py [--trials 20] [--seed 0] [--out bench-data/sigkill]

Each command runs as a subprocess of the real CLI (``python -m ilgate …``) on tiny inputs (a
12-episode synthetic release, a tiny bc rung trained for 400 steps (its state saved at step 200),
an offline-only gate file that promotes) and is sent SIGKILL at a random point: half of the kills
anywhere between the end of the CLI's imports and the end of the run, half inside the command's
own work — after it first touches the workspace (the freeze's staging, train's scratch folder,
gate run's report staging), uniformly over the rest of the run, where the store commit, the
manifest, the report swap and the ledger append happen. A run that ends before its kill is not
counted as a kill (the estimate of its length is shortened and the trial repeated), so each
command gets ``--trials`` real kills. Every trial starts from the same workspace state as the
uninterrupted reference run (a fresh workspace for the freeze, a
copy of the reference workspace without the command's outputs for train and gate run). After
each kill the harness checks, in-process:

  - every manifest left behind parses, and verifies: a release's files against their sha256
    (``verify_release``), a processor's statistics and golden batch (``verify_processor``), a
    checkpoint's folder (``verify_folder``);
  - the ledger parses and its chain verifies (a torn last line is counted; it must be set aside,
    not block); every decision.json left in reports/ is intact (`gate check` exits 0 or 3);

then reruns the same command through the CLI in-process and compares it with the reference: the
same release id; the same checkpoint id (a killed training resumes from its saved state, bit for
bit); the same run id, report digest and verdict, exactly one ledger entry for the candidate, and
`gate check` exit 0. It prints one line per trial and a summary per command; any problem makes the
exit status 1.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")

from typer.testing import CliRunner  # noqa: E402

from ilgate.cli import app  # noqa: E402
from ilgate.ledger import Ledger  # noqa: E402
from ilgate.policies.checkpoint import read_manifest, verify_folder  # noqa: E402
from ilgate.processor import verify_processor  # noqa: E402
from ilgate.release.freeze import verify_release  # noqa: E402
from ilgate.release.synthetic import write_ilgate_dataset  # noqa: E402
from ilgate.workspace import Workspace, init_workspace  # noqa: E402

TRAIN_TOML = """[policy]
dim_model = 16
n_heads = 2
dim_feedforward = 32
n_encoder_layers = 1

[train]
steps = 400
batch_size = 16
val_every = 200
"""
GATE_TOML = """[ladder]
name = "sigkill"
allow_first_approval = true

[[gate]]
name = "offline"
frames = 32
trace_frames = 16

  [[gate.threshold]]
  metric = "action_l1"
  upper = 100.0
"""
SPLIT = ["--split-by", "operator", "--val", "operator=op_b", "--test", "operator=op_c"]


def cli_args(command: str, ids: dict[str, str]) -> list[str]:
    if command == "freeze":
        return ["freeze-dataset", "../data", *SPLIT, "--json"]
    if command == "train":
        return ["train", "--stage", "bc", "--release", ids["release"], "--processor", ids["processor"],
                "--config", "../train.toml", "--no-progress", "--json"]
    return ["gate", "run", "--checkpoint", ids["checkpoint"], "--gates", "../gates.toml", "--json"]


def in_process(ws_root: Path, args: list[str]):
    cwd = Path.cwd()
    os.chdir(ws_root)
    try:
        return CliRunner().invoke(app, args)
    finally:
        os.chdir(cwd)


def marker(command: str, ws_root: Path) -> bool:
    """Has the command started its own work in the workspace (past imports and argument parsing)?"""
    if command == "gate":
        return any((ws_root / "reports").glob(".staging-*")) or any((ws_root / "reports").glob("run-*"))
    return (ws_root / ".ilgate" / "tmp").exists()


def launch(command: str, ws_root: Path, args: list[str], kill_at=None) -> dict:
    """Run ``ilgate args`` in ``ws_root``; ``kill_at(elapsed, t_marker)`` -> True sends SIGKILL.

    Returns the elapsed time at the end, when the command first touched the workspace, whether it
    was killed, and (not killed) its exit code and last stdout line.
    """
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "ilgate", *args], cwd=ws_root, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    t_marker = None
    while proc.poll() is None:
        elapsed = time.perf_counter() - start
        if t_marker is None and marker(command, ws_root):
            t_marker = elapsed
        if kill_at is not None and kill_at(elapsed, t_marker):
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return {"killed": True, "elapsed": elapsed, "t_marker": t_marker}
        time.sleep(0.005)
    out, err = proc.communicate()
    return {
        "killed": False,
        "elapsed": time.perf_counter() - start,
        "t_marker": t_marker,
        "rc": proc.returncode,
        "stdout": out,
        "stderr": err,
    }


def reference_run(command: str, ws_root: Path, args: list[str]) -> tuple[dict, dict]:
    run = launch(command, ws_root, args)
    if run["rc"] not in (0, 3) or run["t_marker"] is None:
        raise SystemExit(f"reference run failed: ilgate {' '.join(args)}\n{run['stderr'][-2000:]}")
    return run, json.loads(run["stdout"].strip().splitlines()[-1])


# ---- after a kill ----------------------------------------------------------------------------
def check_workspace(ws: Workspace) -> tuple[list[str], dict[str, int]]:
    """Problems with what a killed command left, and counts of what was there."""
    problems, seen = [], {"manifests": 0, "ledger_entries": 0, "torn": 0, "decisions": 0}
    for rid in ws.manifest_ids("datasets"):
        seen["manifests"] += 1
        try:
            problems += [f"release {rid}: {p}" for p in verify_release(ws, rid)]
        except Exception as exc:  # noqa: BLE001 - the harness reports whatever a check raises
            problems.append(f"release {rid}: {exc}")
    for pid in ws.manifest_ids("processors"):
        seen["manifests"] += 1
        try:
            problems += [f"processor {pid}: {p}" for p in verify_processor(ws, pid)]
        except Exception as exc:  # noqa: BLE001
            problems.append(f"processor {pid}: {exc}")
    for cid in ws.manifest_ids("checkpoints"):
        seen["manifests"] += 1
        try:
            m = read_manifest(ws, cid)
            verify_folder(ws.checkpoint_dir(cid), m.files, cid)
        except Exception as exc:  # noqa: BLE001
            problems.append(f"checkpoint {cid}: {exc}")
    if ws.ledger.exists():
        try:
            entries, torn = Ledger(ws.ledger).read()
            seen["ledger_entries"], seen["torn"] = len(entries), int(torn is not None)
        except Exception as exc:  # noqa: BLE001
            problems.append(f"ledger: {exc}")
    for decision in sorted(ws.reports.glob("run-*/decision.json")):
        seen["decisions"] += 1
        result = in_process(ws.root, ["gate", "check", str(decision)])
        if result.exit_code not in (0, 3):
            problems.append(
                f"{decision.parent.name}: gate check exit {result.exit_code}: {result.stderr.strip()}"
            )
    return problems, seen


def leftovers(ws: Workspace) -> int:
    """Staging folders a kill left behind (garbage, never referenced by a manifest)."""
    scratch = ws.store / "tmp"
    staged = [p for p in scratch.glob("*") if p.name != "train"] if scratch.is_dir() else []
    return len(staged) + len(list(ws.reports.glob(".staging-*"))) + len(list(ws.reports.glob(".old-*")))


# ---- one command -------------------------------------------------------------------------------
def fresh_workspace(command: str, base: Path, ref: Workspace, trial: int) -> Workspace:
    root = base / f"{command}-{trial:02d}"
    shutil.rmtree(root, ignore_errors=True)
    if command == "freeze":
        return init_workspace(root)
    # The reference workspace as it was before this command ran.
    ignore = {"train": shutil.ignore_patterns("checkpoints", "tmp", "reports", "ledger.jsonl"),
              "gate": shutil.ignore_patterns("tmp", "run-*", "ledger.jsonl*")}[command]
    shutil.copytree(ref.root, root, ignore=ignore, symlinks=True)
    (root / "manifests" / "checkpoints").mkdir(exist_ok=True)
    (root / "reports").mkdir(exist_ok=True)
    return Workspace(root=root, store=root / ".ilgate")


def compare(command: str, ws: Workspace, payload: dict, reference: dict) -> list[str]:
    if command == "freeze":
        return [] if payload["release_id"] == reference["release_id"] else \
            [f"release id {payload['release_id']} != {reference['release_id']}"]
    if command == "train":
        return [] if payload["checkpoint_id"] == reference["checkpoint_id"] else \
            [f"checkpoint id {payload['checkpoint_id']} != {reference['checkpoint_id']}"]
    problems = []
    if (payload["run_id"], payload["decision"]) != (reference["run_id"], reference["decision"]):
        problems.append(f"run {payload['run_id']} {payload['decision']} != {reference['run_id']} "
                        f"{reference['decision']}")
    digest = json.loads((ws.root / payload["report_path"]).read_text())["digest"]
    if digest != reference["report_digest"]:
        problems.append(f"report digest {digest[:12]} != {reference['report_digest'][:12]}")
    entries, _ = Ledger(ws.ledger).read()
    if len(entries) != 1:
        problems.append(f"{len(entries)} ledger entries after the rerun, expected 1")
    check = in_process(ws.root, ["gate", "check", payload["decision_path"]])
    if check.exit_code != 0:
        problems.append(f"gate check exit {check.exit_code}: {check.stderr.strip()}")
    return problems


def trials(command: str, n: int, rng: random.Random, base: Path, ref: Workspace, ids: dict[str, str],
           timing: dict, imports: float, reference: dict) -> dict:
    args = cli_args(command, ids)
    figures = {"kills": 0, "kills_in_work": 0, "ended_before_kill": 0, "output_already_published": 0,
               "resumable_state_left": 0, "staging_left": 0, "staging_left_after_rerun": 0, "torn_ledger": 0,
               "manifests_checked": 0, "problems": 0, "reruns_match": 0}
    wall, work = timing["elapsed"], timing["elapsed"] - timing["t_marker"]
    attempt = 0
    while figures["kills"] < n and attempt < 3 * n:
        ws = fresh_workspace(command, base, ref, attempt)
        in_work = figures["kills"] % 2 == 1
        if in_work:  # inside the command's own work: after it touches the workspace
            frac = rng.random()
            kill_at = lambda e, m, frac=frac, work=work: m is not None and e >= m + frac * work  # noqa: E731
            where = f"work+{frac:4.0%}"
        else:
            delay = rng.uniform(0.8 * imports, wall)
            kill_at = lambda e, m, delay=delay: e >= delay  # noqa: E731
            where = f"{delay:5.1f} s "
        run = launch(command, ws.root, args, kill_at)
        attempt += 1
        if not run["killed"]:  # ended first: this machine ran it faster than the estimate
            figures["ended_before_kill"] += 1
            if run["t_marker"] is not None:
                work = 0.9 * (run["elapsed"] - run["t_marker"])
            wall = 0.9 * run["elapsed"]
            shutil.rmtree(ws.root, ignore_errors=True)
            continue
        figures["kills"] += 1
        figures["kills_in_work"] += int(run["t_marker"] is not None)
        problems, seen = check_workspace(ws)
        staged = leftovers(ws)
        state = any((ws.store / "tmp" / "train").glob("*/state.json"))
        published = {
            "freeze": bool(ws.manifest_ids("datasets")),
            "train": bool(ws.manifest_ids("checkpoints")),
            "gate": any(ws.reports.glob("run-*/decision.json")),
        }[command]
        figures["output_already_published"] += int(published)
        figures["resumable_state_left"] += int(state)
        figures["staging_left"] += int(staged > 0)
        figures["torn_ledger"] += seen["torn"]
        figures["manifests_checked"] += seen["manifests"]
        rerun = in_process(ws.root, args)
        if rerun.exit_code not in (0, 3):
            problems.append(f"rerun exit {rerun.exit_code}: {rerun.stderr.strip()[-300:]}")
        else:
            mismatch = compare(command, ws, json.loads(rerun.stdout.strip().splitlines()[-1]), reference)
            problems += mismatch
            figures["reruns_match"] += int(not mismatch)
        after = leftovers(ws)  # the rerun sweeps the killed process's staging (a dead pid on this host)
        figures["staging_left_after_rerun"] += int(after > 0)
        figures["problems"] += len(problems)
        print(f"  {command:<6} kill {figures['kills']:2d} at {run['elapsed']:5.1f} s ({where}, work began at "
              f"{run['t_marker'] if run['t_marker'] is None else round(run['t_marker'], 1)} s): "
              f"{'published ' if published else ''}{'state ' if state else ''}manifests {seen['manifests']} "
              f"ledger {seen['ledger_entries']}{' torn' if seen['torn'] else ''} staging left {staged} "
              f"(after the rerun {after}) -> "
              + ("rerun matches" if not problems else "; ".join(problems)), flush=True)
        shutil.rmtree(ws.root, ignore_errors=True)
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=20, help="kills per command (>= 20 for the figures)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "bench-data" / "sigkill")
    parser.add_argument("--commands", default="freeze,train,gate")
    opts = parser.parse_args()
    rng = random.Random(opts.seed)
    base = opts.out.resolve()
    shutil.rmtree(base, ignore_errors=True)
    base.mkdir(parents=True)
    write_ilgate_dataset(base / "data", 12)
    (base / "train.toml").write_text(TRAIN_TOML)
    (base / "gates.toml").write_text(GATE_TOML)

    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import ilgate.cli"], check=True)
    imports = time.perf_counter() - start
    ref = init_workspace(base / "reference")
    timing, refs, ids = {}, {}, {}
    timing["freeze"], refs["freeze"] = reference_run("freeze", ref.root, cli_args("freeze", ids))
    ids["release"] = refs["freeze"]["release_id"]
    ids["processor"] = in_process(ref.root, ["freeze-processor", "--release", ids["release"]]).stdout.strip()
    shutil.rmtree(ref.store / "tmp", ignore_errors=True)  # train's marker is the scratch folder
    timing["train"], refs["train"] = reference_run("train", ref.root, cli_args("train", ids))
    ids["checkpoint"] = refs["train"]["checkpoint_id"]
    timing["gate"], refs["gate"] = reference_run("gate", ref.root, cli_args("gate", ids))
    refs["gate"]["report_digest"] = json.loads((ref.root / refs["gate"]["report_path"]).read_text())["digest"]
    print(
        f"reference (uninterrupted, subprocess): imports {imports:.1f} s; "
        + ", ".join(f"{c} {t['elapsed']:.1f} s (work from {t['t_marker']:.1f} s)" for c, t in timing.items())
        + f"; release {ids['release']}, checkpoint {ids['checkpoint']}, run {refs['gate']['run_id']} "
        f"{refs['gate']['decision']}",
        flush=True,
    )

    summary, failed = {}, False
    for command in [c.strip() for c in opts.commands.split(",") if c.strip()]:
        figures = trials(command, opts.trials, rng, base, ref, ids, timing[command], imports, refs[command])
        summary[command] = figures
        failed |= figures["problems"] > 0
        print(f"{command}: {json.dumps(figures)}", flush=True)
    print(
        json.dumps(
            {
                "imports_s": round(imports, 2),
                "reference_s": {
                    k: {"wall": round(t["elapsed"], 2), "work_from": round(t["t_marker"], 2)}
                    for k, t in timing.items()
                },
                "figures": summary,
            }
        )
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
