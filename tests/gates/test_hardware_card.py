"""hardware_card: the trial card is written (never executed) from earlier results; and the
timing gates end to end through the runner, the report and ``gate check``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest

from ilgate.gates import GATES
from ilgate.gates.config import parse_gate_text
from ilgate.gates.delay_drop import DelayDropSummary, ProfileOutcome
from ilgate.gates.runner import RunInputs, input_refs, run_gates
from ilgate.gates.shadow import ShadowSummary
from ilgate.hashing import file_sha256
from ilgate.ledger import Ledger, previous_approved
from ilgate.report.verify import check_decision
from ilgate.verdicts import GateResult, GateStatus
from ilgate.workspace import Workspace

from .timing_world import context, world

pytestmark = pytest.mark.sim
GATE = GATES["hardware_card"]


def _earlier() -> dict[str, GateResult]:
    return {name: GateResult(gate=name, owner=GATES[name].owner, status=GateStatus.PASS, metrics={"x": 0})
            for name in ("delay_drop", "shadow")}


def _summaries() -> dict[str, object]:
    """What delay_drop and shadow hand the card, typed (no details dict is read)."""
    profile = ProfileOutcome(latency_steps=0, drop_rate=0.0, in_budget=True, deadline_miss_rate=0.1,
                             underrun_rate=0.2, action_age_max_s=0.15)
    late = ProfileOutcome(latency_steps=8, drop_rate=0.0, in_budget=False, deadline_miss_rate=1.0,
                          underrun_rate=0.9, action_age_max_s=0.15)
    shadow = ShadowSummary(ood_threshold=2.0, request_ticks=3, intervention_requests_per_episode=0.5,
                           ood_score_p95=1.2, projection_rate=0.3, contact_force_p99=12.0)
    return {"delay_drop": DelayDropSummary(profiles=(profile, late)), "shadow": shadow}


def _workspace_copy(tmp_path: Path) -> Workspace:
    w = world()
    root = Path(shutil.copytree(w.ws.root, tmp_path / "ws"))
    return Workspace(root=root, store=root / w.ws.store.relative_to(w.ws.root))


def test_card_is_written_not_executed_with_thresholds_from_earlier_gates(tmp_path):
    ctx = context("hardware_card", earlier=_earlier(), summaries=_summaries(), out=tmp_path / "report")
    r = GATE.run(ctx)
    assert r.status == GateStatus.PASS and r.owner == "previous approved checkpoint"
    assert r.metrics["executed"] == 0 and r.metrics["abort_thresholds_missing"] == 0
    paths = {a.name: ctx.report_dir / a.path for a in r.artifacts}
    assert sorted(paths) == ["trial_card", "trial_card_md"]
    assert (
        paths["trial_card"] == ctx.report_dir / "trial_card.json"
        and paths["trial_card_md"].name == "trial_card.md"
    )
    assert all(file_sha256(p) == a.sha256 for a, p in zip(r.artifacts, paths.values(), strict=True))
    card = json.loads(paths["trial_card"].read_text())
    assert card["status"] == "not executed"
    assert card["checkpoint"]["id"] == world().chunked.manifest.checkpoint_id and card["checkpoint"]["files"]
    assert all(not s["name"] and not s["signature"] for s in card["sign_off"])
    assert "E-stop" in card["stop_authority"]["independent_stop"]
    sources = " ".join(a["source"] for a in card["abort_thresholds"])
    assert "delay_drop: worst in-budget deadline_miss_rate at drop 0: 0.1" in sources  # lat8 is out of budget
    assert "shadow: ood_threshold; shadow p95 was 1.2" in sources
    assert card["evidence"] == {n: {"status": "pass", "owner": GATES[n].owner, "artifacts": []}
                                for n in ("delay_drop", "shadow")}
    assert "the baseline's p99 contact force in shadow was 12 N" in card["envelope"]["force_source"]
    env = card["envelope"]
    safety = world().release.task_card.safety
    assert all(lo >= s for lo, s in zip(env["workspace_m"]["lo"], safety.workspace_lo, strict=True))
    assert all(hi <= s for hi, s in zip(env["workspace_m"]["hi"], safety.workspace_hi, strict=True))
    assert env["contact_force_limit_n"] == pytest.approx(0.5 * safety.contact_force_limit)
    assert 0 < env["max_eef_speed_m_s"] < 1.0
    text = paths["trial_card_md"].read_text()
    assert "NOT EXECUTED" in text and "Sign-off" in text and "Abort thresholds" in text
    assert "not executed" in r.evidence["stop_authority"]


def _promote(ws: Workspace, ladder: str, checkpoint_id: str, seq: int) -> None:
    run_id = f"run-{seq:016x}"
    decision = SimpleNamespace(decision="promote", digest=f"{seq:064x}", ladder=ladder,
                               task=world().release.task_card.task, stage="bc", checkpoint_id=checkpoint_id,
                               release_id=world().release.release_id, run_id=run_id, baseline_id=None,
                               first_approval=True, rollback_target=None, processor_id="proc-x",
                               gate_file_digest="g" * 64, report=SimpleNamespace(digest=f"{seq:064x}"),
                               format="ilgate.decision/3", run_options=None)
    Ledger(ws.ledger).append_promotion(decision, f"reports/{run_id}/decision.json")


def test_missing_sources_fail_the_card_and_rollback_comes_from_the_runner(tmp_path):
    ws = _workspace_copy(tmp_path)
    _promote(ws, "default", "ckpt-00000000000000aa", 1)
    prev = previous_approved(Ledger(ws.ledger), "default", world().release.task_card.task,
                             world().chunked.manifest.checkpoint_id)
    ctx = context("hardware_card", '[[gate.threshold]]\nmetric = "abort_thresholds_missing"\nupper = 0',
                  previous_approved=prev, out=tmp_path / "report")
    r = GATE.run(ctx)
    assert r.status == GateStatus.FAIL and r.metrics["abort_thresholds_missing"] == 2
    assert r.details["missing"] == ["delay_drop", "shadow"]
    assert r.metrics["rollback_available"] == 1
    assert r.details["card"]["rollback"]["previous_approved_checkpoint"] == "ckpt-00000000000000aa"


TIMING_LADDER = """
[ladder]
name = "timing"

[[gate]]
name = "sequence_replay"
windows = 1

[[gate]]
name = "delay_drop"
episodes = 1
horizon = 20
latency_steps = [0, 3]
drop_rates = [0.0]
  [[gate.threshold]]
  metric = "invariant_violations"
  upper = 0

[[gate]]
name = "shadow"
episodes = 1
horizon = 20

[[gate]]
name = "hardware_card"
  [[gate.threshold]]
  metric = "abort_thresholds_missing"
  upper = 0
"""


def test_timing_gates_end_to_end_through_the_runner(tmp_path):
    w, ws = world(), _workspace_copy(tmp_path)
    gate_path = ws.gate_file
    gate_path.write_text(TIMING_LADDER)
    refs = input_refs(ws, w.chunked, None, w.release, w.processor, gate_path, w.release_path)
    inputs = RunInputs(
        workspace=ws,
        candidate=w.chunked,
        baseline=None,
        release=w.release,
        release_path=w.release_path,
        processor=w.processor,
        ladder=parse_gate_text(TIMING_LADDER),
        gate_file=gate_path,
        refs=refs,
    )
    out = run_gates(inputs, keep_going=True)
    assert [r.gate for r in out.results] == ["sequence_replay", "delay_drop", "shadow", "hardware_card"]
    assert all(r.status == GateStatus.PASS for r in out.results), [r.reason for r in out.results]
    assert (out.report_dir / "trial_card.json").is_file() and (out.report_dir / "trial_card.md").is_file()
    assert not check_decision(out.decision_path).problems  # the card and every artifact verify
    report = json.loads(out.report_path.read_text())
    rows = {c["id"]: c for c in report["checklist"]}
    assert rows["no_expired_chunk"]["status"] == "evidence"
    assert rows["stop_authority"]["status"] == "evidence"
    assert any(e.startswith("shadow:") for e in rows["no_new_safety_classes"]["evidence"])
    md = (out.report_dir / "report.md").read_text()
    assert "Delay/drop: closed loop per fault profile" in md and "| 3 | 0 | no |" in md
    html = (out.report_dir / "report.html").read_text()
    assert "Closed loop under latency and drop" in html and "Action jump at chunk boundaries" in html


def test_the_decision_and_the_trial_card_name_the_same_rollback(tmp_path):
    """One rule for "previous approved" (ilgate.ledger.previous_approved). The ledger used to be
    filtered by ladder and task for the decision but by task alone for the trial card, so a
    newer approval of another ladder for the same task made the two name different checkpoints."""
    w, ws = world(), _workspace_copy(tmp_path)
    _promote(ws, "timing", "ckpt-00000000000000aa", 1)
    _promote(ws, "other", "ckpt-00000000000000bb", 2)  # newer, same task, another ladder
    text = '[ladder]\nname = "timing"\n\n[[gate]]\nname = "hardware_card"\n'
    ws.gate_file.write_text(text)
    refs = input_refs(ws, w.chunked, None, w.release, w.processor, ws.gate_file, w.release_path)
    inputs = RunInputs(workspace=ws, candidate=w.chunked, baseline=None, release=w.release,
                       release_path=w.release_path, processor=w.processor, ladder=parse_gate_text(text),
                       gate_file=ws.gate_file, refs=refs)
    out = run_gates(inputs, record=False)
    decision = json.loads(out.decision_path.read_text())
    card = json.loads((out.report_dir / "trial_card.json").read_text())
    assert decision["rollback_target"]["checkpoint_id"] == "ckpt-00000000000000aa"
    assert card["rollback"]["previous_approved_checkpoint"] == "ckpt-00000000000000aa"
    assert card["rollback"]["ledger"]["seq"] == decision["rollback_target"]["ledger_seq"] == 0
