"""The promotion checklist renders from what the gates declare (``sources``), never from a table
of gate names inside the report."""

from __future__ import annotations

from ilgate.report.checklist import ACROSS_LADDER, CHECKLIST, ITEM_IDS, render_checklist
from ilgate.verdicts import GateResult, GateStatus

INPUTS = {"checkpoint": {"id": "ckpt-1", "files": [{}, {}]}, "release": {"id": "rel-1"},
          "processor": {"id": "proc-1"}, "gate_file": {"sha256": "ab" * 32},
          "code": {"commit": "c0ffee" * 6, "dirty": False}, "evaluator_version": "1"}


def result(gate: str, status: GateStatus = GateStatus.PASS, **evidence: str) -> GateResult:
    return GateResult(gate=gate, owner="someone", status=status, evidence=evidence)


def rows(results, sources):
    return {r["id"]: r for r in render_checklist(results, INPUTS, sources)}


def test_every_item_is_rendered_in_the_seed_order():
    assert [r["id"] for r in render_checklist([], INPUTS, {})] == list(ITEM_IDS)
    assert [i.id for i in CHECKLIST] == list(ITEM_IDS)


def test_evidence_is_listed_in_the_order_the_sources_give():
    got = rows([result("offline", act_gain_separated="L1 0.1 vs 0.2"),
                result("simulation", act_gain_separated="paired on 20 seeds")],
               {"act_gain_separated": ("simulation", "offline")})
    assert got["act_gain_separated"] == {
        "id": "act_gain_separated",
        "text": next(i.text for i in CHECKLIST if i.id == "act_gain_separated"),
        "status": "evidence",
        "evidence": ["simulation: paired on 20 seeds", "offline: L1 0.1 vs 0.2", ACROSS_LADDER],
    }


def test_ladder_wide_items_point_at_the_ladder_run():
    # one checkpoint cannot show plain-BC failure or a separated ACT gain: the ladder run does
    got = rows(
        [result("simulation", bc_failure="not applicable: candidate stage act")],
        {"bc_failure": ("simulation",)},
    )
    assert got["bc_failure"]["status"] == "not applicable"
    assert got["bc_failure"]["evidence"] == ["simulation: not applicable: candidate stage act", ACROSS_LADDER]
    assert "ilgate ladder run" in ACROSS_LADDER
    assert {i.id for i in CHECKLIST if i.across_ladder} == {"bc_failure", "act_gain_separated"}
    assert all(ACROSS_LADDER not in r["evidence"] for r in render_checklist([], INPUTS, {})
               if r["id"] not in ("bc_failure", "act_gain_separated"))


def test_statuses():
    sources = {"bc_failure": ("simulation",), "no_expired_chunk": ("delay_drop",),
               "no_new_safety_classes": ("simulation", "shadow"), "stop_authority": ("hardware_card",)}
    got = rows([result("simulation", bc_failure="not applicable: candidate stage act",
                       no_new_safety_classes="open: no baseline to compare"),
                result("hardware_card", GateStatus.SKIPPED)], sources)
    assert got["bc_failure"]["status"] == "not applicable"  # the gate said so, with its reason
    assert got["no_new_safety_classes"]["status"] == "open"
    assert got["no_expired_chunk"] == {**got["no_expired_chunk"], "status": "not applicable",
                                       "evidence": ["no gate in this ladder provides it (needs delay_drop)"]}
    assert got["stop_authority"]["status"] == "open"
    assert got["stop_authority"]["evidence"] == ["hardware_card did not run"]
    assert got["golden_batch"]["evidence"] == ["no registered gate provides it"]
    assert got["artifact_hashes"]["status"] == "evidence"  # the run's own hashes, whatever the gates
    assert "checkpoint ckpt-1 (2 files hashed)" in got["artifact_hashes"]["evidence"][0]


def test_a_gate_that_ran_without_evidence_means_not_applicable():
    got = rows([result("delay_drop")], {"no_expired_chunk": ("delay_drop",)})
    assert got["no_expired_chunk"]["status"] == "not applicable"
    assert got["no_expired_chunk"]["evidence"] == [
        "delay_drop ran; the item does not apply to this candidate"
    ]


def test_evidence_from_a_gate_not_among_the_sources_is_ignored():
    got = rows([result("offline", bc_failure="says something")], {"bc_failure": ("simulation",)})
    assert got["bc_failure"]["status"] == "not applicable"
