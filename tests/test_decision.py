"""decision.json: verdict, failed thresholds with owners, rubber stamp, rollback target, digests."""

from __future__ import annotations

import pytest

from tests.gates.fakes import ladder_text, make_inputs, make_workspace, read_json, registry
from ilgate.decision import decision_digest
from ilgate.gates.runner import run_gates
from ilgate.hashing import digest
from ilgate.ledger import Ledger


@pytest.fixture
def ws(tmp_path):
    return make_workspace(tmp_path / "ws")


def run(ws, text, **kw):
    reg = registry(baseline_value=kw.pop("baseline_value", 1.0))
    baseline = kw.pop("baseline", False)
    candidate_id = kw.pop("candidate_id", "ckpt-00000000000000c1")
    inputs = make_inputs(ws, text, reg, baseline=baseline, candidate_id=candidate_id)
    return run_gates(inputs, registry=reg, **kw)


def test_rejected_decision_lists_each_failed_threshold_with_its_owner(ws):
    out = run(ws, ladder_text(replay=0.3), baseline=True, keep_going=True)
    d = read_json(out.decision_path)
    assert d["decision"] == "reject" and d["rubber_stamp"] is False
    assert d["failed_thresholds"] == [
        {"gate": "sequence_replay", "metric": "score", "bound": "score >= 0.5", "value": 0.3, "baseline": 1.0,
         "owner": "horizon/aggregation config", "reason": "score = 0.3 violates score >= 0.5"},
        {"gate": "sequence_replay", "metric": "score", "bound": "score - baseline >= -0.1", "value": 0.3,
         "baseline": 1.0, "owner": "horizon/aggregation config",
         "reason": "score = 0.3 against baseline 1 (change -0.7) violates score - baseline >= -0.1"}]
    assert d["blocking"][0].startswith("gate sequence_replay failed (owner: horizon/aggregation config)")
    assert [g["status"] for g in d["gates"]] == ["pass", "fail", "pass"]
    assert d["baseline_id"] == "ckpt-00000000000000b0" and d["checkpoint_id"] == "ckpt-00000000000000c1"
    assert not Ledger(ws.ledger).entries()  # a reject never enters the ledger


def test_promotion_without_baseline_is_a_rubber_stamp_and_enters_the_ledger(ws):
    out = run(ws, ladder_text())
    d = read_json(out.decision_path)
    assert d["decision"] == "promote" and d["rubber_stamp"] is True
    assert d["rubber_stamp_reasons"] == ["no baseline checkpoint: the candidate was not compared with anything"]
    assert [t["bound"] for t in d["not_evaluated"]] == ["score - baseline >= -0.1"]
    assert d["failed_thresholds"] == [] and d["blocking"] == []
    assert d["rollback_target"] is None  # the first approved checkpoint has nothing to roll back to
    entry = Ledger(ws.ledger).entries()[0]
    assert (entry.checkpoint_id, entry.decision_digest, entry.stage) == (d["checkpoint_id"], d["digest"], "bc")
    assert entry.decision_path == f"reports/{out.run_id}/decision.json"


def test_rollback_target_is_the_last_approved_checkpoint(ws):
    first = read_json(run(ws, ladder_text()).decision_path)
    second = read_json(run(ws, ladder_text(), candidate_id="ckpt-00000000000000c2").decision_path)
    assert second["rollback_target"]["checkpoint_id"] == first["checkpoint_id"]
    assert second["rollback_target"]["ledger_seq"] == 0
    # Re-running the first candidate: its rollback target is the other approved one, not itself,
    # and the ledger does not grow for a decision it already holds.
    again = read_json(run(ws, ladder_text()).decision_path)
    assert again["rollback_target"]["checkpoint_id"] == "ckpt-00000000000000c2"
    assert len(Ledger(ws.ledger).entries()) == 3


def test_digests(ws):
    out = run(ws, ladder_text())
    d = read_json(out.decision_path)
    report = read_json(out.report_path)
    assert decision_digest(d) == d["digest"]
    assert d["report"] == {"path": f"reports/{out.run_id}/report.json", "digest": report["digest"]}
    assert d["inputs"] == report["inputs"] and d["inputs_digest"] == digest(report["inputs"])
    inputs = d["inputs"]
    assert set(inputs) == {"checkpoint", "baseline", "release", "processor", "gate_file", "code",
                           "evaluator_version", "run_options"}
    assert {f["path"].rsplit("/", 1)[1] for f in inputs["checkpoint"]["files"]} == {"model.safetensors", "config.json"}
    assert set(d["rendered"]) == {"report.html", "report.md"}
