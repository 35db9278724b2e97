"""The real pieces end to end: scripted Lift demonstrations -> frozen release and processor ->
two tiny BC checkpoints -> both gates (real robosuite rollouts, 2 episodes per arm) -> report,
decision, ledger, and `gate check` returning 0, 3 and 1.

One workspace is built per module (about a minute on 2 cores); the tests then differ only in
the gate file they run.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.gates.runner import load_inputs, run_gates
from ilgate.hashing import file_sha256
from ilgate.ledger import Ledger
from ilgate.workspace import init_workspace

pytestmark = [pytest.mark.sim, pytest.mark.slow]
cli = CliRunner()
TINY = {"policy": {"dim_model": 32, "n_heads": 2, "dim_feedforward": 64, "n_encoder_layers": 1},
        "train": {"steps": 25, "batch_size": 16, "val_every": 10}}

LADDER = """
[ladder]
name = "e2e"

[[gate]]
name = "offline"
frames = 40
trace_frames = 20
  [[gate.threshold]]
  metric = "action_l1"
  upper = {l1_upper}
  [[gate.threshold]]
  metric = "action_l1"
  direction = "lower_is_better"
  relative = 10.0

[[gate]]
name = "simulation"
episodes = 2
horizon = 40
  [[gate.threshold]]
  metric = "success_rate"
  lower = 0.0
  [[gate.threshold]]
  metric = "success_rate"
  direction = "higher_is_better"
  absolute = -1.0
"""


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset
    from ilgate.sim.collect import collect
    from ilgate.train.loop import train

    root = tmp_path_factory.mktemp("e2e")
    ws = init_workspace(root / "ws")
    collect("lift", 12, 0, root / "lift", progress=False)
    release = freeze_dataset(ws, root / "lift")
    proc = freeze_processor(ws, release.release_id)
    cand = train(ws, "bc", release.release_id, proc.processor_id, config=TINY, seed=0, progress=False)
    base = train(ws, "bc", release.release_id, proc.processor_id, config=TINY, seed=1, progress=False)
    (root / "lenient.toml").write_text(LADDER.format(l1_upper=5.0))
    (root / "strict.toml").write_text(LADDER.format(l1_upper=1e-6))
    return {
        "ws": ws,
        "root": root,
        "release": release,
        "cand": cand.checkpoint_id,
        "base": base.checkpoint_id,
    }


def _run(world, gate_file, baseline=True):
    ws = world["ws"]
    inputs = load_inputs(ws, world["cand"], world["base"] if baseline else None, world["root"] / gate_file)
    return run_gates(inputs)


def _check(path, monkeypatch, ws, *args):
    monkeypatch.chdir(ws.root)
    return cli.invoke(app, ["gate", "check", str(path), *args])


def test_promotion_with_a_baseline(world, monkeypatch):
    ws, release = world["ws"], world["release"]
    out = _run(world, "lenient.toml")
    assert out.decision == "promote" and not out.first_approval
    d = json.loads(out.decision_path.read_text())
    assert (d["checkpoint_id"], d["baseline_id"], d["stage"]) == (world["cand"], world["base"], "bc")
    assert d["failed_thresholds"] == [] and d["not_evaluated"] == [] and d["rollback_target"] is None
    assert d["inputs"]["release"]["id"] == release.release_id
    report = json.loads(out.report_path.read_text())
    offline, sim = report["gates"]
    # offline: both arms on the same sampled test frames
    assert offline["metrics"]["frames"] == offline["baseline_metrics"]["frames"] == min(40, sum(
        e.length for e in release.episodes if e.split == "test"))
    assert set(offline["metrics"]) >= {"action_l1.dim.dx", "action_l2.dim.gripper", "endpoint_error_m",
                                       "saturation_rate"}
    assert any(k.startswith("action_l1.phase.") for k in offline["metrics"])
    assert offline["metrics"]["integrity_problems"] == 0  # release re-hashed, golden batch recomputed
    assert offline["evidence"]["golden_batch"].startswith(f"release {release.release_id} files re-hashed")
    # simulation: held-out seeds shared by both arms, the test split's calibration epoch
    seeds = sim["details"]["seeds"]
    assert len(seeds) == 2 and not set(seeds) & {e.seed for e in release.episodes}
    assert sim["details"]["epochs"] == release.splits.held_out["test"]["calibration_epoch"]
    episodes = json.loads((out.report_dir / "artifacts/simulation/episodes.json").read_text())
    assert [r["seed"] for r in episodes["candidate"]] == [r["seed"] for r in episodes["baseline"]] == seeds
    assert all(1 <= r["length"] <= 40 for r in episodes["candidate"])
    assert sim["metrics"]["episodes"] == 2 and "success_rate.ci_high" in sim["metrics"]
    html = (out.report_dir / "report.html").read_text()
    assert html.count("<svg") == 4 and "Promotion checklist" in html
    # the promotion is in the ledger, and the CI check passes
    assert Ledger(ws.ledger).entries()[-1].decision_digest == d["digest"]
    res = _check(out.decision_path, monkeypatch, ws)
    assert res.exit_code == 0, res.output

    # Re-running on the same checkpoint with the same seeds gives the same digests.
    again = _run(world, "lenient.toml")
    assert again.run_id == out.run_id
    assert json.loads(again.report_path.read_text())["digest"] == report["digest"]
    assert json.loads(again.decision_path.read_text())["digest"] == d["digest"]
    assert len(Ledger(ws.ledger).entries()) == 1


def test_reject_and_tamper(world, monkeypatch, tmp_path):
    ws = world["ws"]
    monkeypatch.chdir(ws.root)
    res = cli.invoke(app, ["gate", "run", "--checkpoint", world["cand"], "--gates",
                           str(world["root"] / "strict.toml"), "--json"])
    assert res.exit_code == 3, res.output
    payload = json.loads(res.stdout)
    assert payload["decision"] == "reject" and payload["first_approval"] is False  # only a promotion is one
    decision = ws.root / payload["decision_path"]
    d = json.loads(decision.read_text())
    assert [(f["gate"], f["metric"], f["owner"]) for f in d["failed_thresholds"]] == [
        ("offline", "action_l1", "dataset/processors")]
    assert [g["status"] for g in d["gates"]] == ["fail", "skipped"]
    junit = tmp_path / "junit.xml"
    res = _check(decision, monkeypatch, ws, "--junit", str(junit))
    assert res.exit_code == 3 and "<testcase" in junit.read_text()

    # A byte changed in the candidate's weights: the check names the file and exits 1.
    weights = next(p for p in ws.checkpoint_dir(world["cand"]).rglob("*.safetensors"))
    original = weights.read_bytes()
    try:
        weights.write_bytes(original[:-1] + bytes([original[-1] ^ 1]))
        res = _check(decision, monkeypatch, ws)
        assert res.exit_code == 1
        assert f"checkpoint file {Path(weights).relative_to(ws.root).as_posix()} was altered" in res.stderr
    finally:
        weights.write_bytes(original)
    assert file_sha256(weights) and _check(decision, monkeypatch, ws).exit_code == 3
