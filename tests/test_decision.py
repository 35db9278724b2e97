"""decision.json: verdict, failed thresholds with owners, first approval, rollback target, digests."""

from __future__ import annotations

import pytest

from ilgate.decision import decision_digest, read_decision
from ilgate.errors import ConfigError
from ilgate.gate_file import parse_gate_file
from ilgate.gates.config import parse_gate_text
from ilgate.gates.runner import run_gates
from ilgate.hashing import digest, digest_without
from ilgate.ledger import GENESIS, Ledger
from tests.gates.fakes import ladder_text, make_inputs, make_workspace, read_json, registry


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
    assert d["decision"] == "reject" and d["first_approval"] is False
    assert d["summary"] == f"reject — {d['blocking'][0]}"
    value_row, change_row = d["failed_thresholds"]
    assert value_row == {"gate": "sequence_replay", "metric": "score", "bound": "score >= 0.5", "value": 0.3,
                         "baseline": 1.0, "owner": "horizon/aggregation config",
                         "reason": "score = 0.3 violates score >= 0.5"}
    assert {k: v for k, v in change_row.items() if k != "reason"} == {
        "gate": "sequence_replay", "metric": "score", "bound": "score - baseline >= -0.1", "value": 0.3,
        "baseline": 1.0, "owner": "horizon/aggregation config"}
    assert change_row["reason"].endswith("violates score - baseline >= -0.1")  # the paired test's words
    assert d["blocking"][0].startswith("gate sequence_replay failed (owner: horizon/aggregation config)")
    assert [g["status"] for g in d["gates"]] == ["pass", "fail", "pass"]
    assert d["baseline_id"] == "ckpt-00000000000000b0" and d["checkpoint_id"] == "ckpt-00000000000000c1"
    assert not Ledger(ws.ledger).entries()  # a reject never enters the ledger


def test_promotion_without_baseline_is_a_first_approval_and_enters_the_ledger(ws):
    out = run(ws, ladder_text())
    d = read_json(out.decision_path)
    assert d["decision"] == "promote" and d["first_approval"] is True and out.first_approval
    assert d["summary"] == "promote — first approval: value bounds only, no baseline"
    assert [t["bound"] for t in d["not_evaluated"]] == ["score - baseline >= -0.1"]
    assert d["failed_thresholds"] == [] and d["blocking"] == []
    assert d["rollback_target"] is None  # the first approved checkpoint has nothing to roll back to
    entry = Ledger(ws.ledger).entries()[0]
    assert (entry.checkpoint_id, entry.decision_digest, entry.stage) == (
        d["checkpoint_id"],
        d["digest"],
        "bc",
    )
    assert entry.first_approval and entry.signature is None  # no key given: unsigned
    assert d["ledger"] == {"sequence": 0, "previous": GENESIS} and d["signature"] is None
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
    assert {f["path"].rsplit("/", 1)[1] for f in inputs["checkpoint"]["files"]} == {
        "model.safetensors",
        "config.json",
    }
    assert set(d["rendered"]) == {"report.html", "report.md"}


def test_first_approval_only_where_the_gate_file_allows_it(ws):
    out = run(ws, ladder_text().replace("allow_first_approval = true", "allow_first_approval = false"))
    d = read_json(out.decision_path)
    assert [g["status"] for g in d["gates"]] == ["pass"] * 3  # every gate passed ...
    assert d["decision"] == "reject" and d["first_approval"] is False  # ... and still no promotion
    assert d["blocking"] == ["no baseline, and the gate file does not allow a first approval "
                             "([ladder] allow_first_approval): run with --baseline"]
    assert not Ledger(ws.ledger).entries()
    # Left out, it is not allowed either: a first approval is a choice the gate file makes. (Each
    # case gates its own checkpoint: gated again, one checkpoint would be past its one attempt.)
    out = run(ws, ladder_text().replace("allow_first_approval = true\n", ""),
              candidate_id="ckpt-00000000000000c2")
    assert read_json(out.decision_path)["decision"] == "reject"
    # With a baseline it is not a first approval, whatever the gate file says.
    out = run(
        ws,
        ladder_text().replace("allow_first_approval = true", "allow_first_approval = false"),
        baseline=True, candidate_id="ckpt-00000000000000c3",
    )
    d = read_json(out.decision_path)
    assert d["decision"] == "promote" and not d["first_approval"]
    assert d["summary"] == "promote — every gate passed against ckpt-00000000000000b0"


@pytest.mark.parametrize("old, new, message", [
    ("allow_first_approval = true", 'allow_first_approval = "yes"',
     "ladder.allow_first_approval must be true or false, got 'yes'"),
    ("allow_first_approval = true", "allow_first_aproval = true",
     "unknown field 'ladder.allow_first_aproval' (known: name, allow_first_approval, allow_overrides, "
     "attempts, strict)"),
    ('name = "test"', 'name = "a/b"', "ladder.name must be a non-empty string without '/', got 'a/b'"),
    *[('name = "test"', f'name = "test"\nattempts = {bad}',
       "ladder.attempts must be an integer from 1 to 20 (the recorded gate runs one checkpoint may have), "
       f"got {shown}") for bad, shown in (("0", "0"), ("-1", "-1"), ('"x"', "'x'"), ("1.5", "1.5"),
                                           ("true", "True"), ("21", "21"))],
])
def test_ladder_table_errors(old, new, message):
    text = ladder_text().replace(old, new, 1)
    with pytest.raises(ConfigError) as err:
        parse_gate_text(text, source="g.toml", registry=registry())
    assert str(err.value) == f"g.toml: {message}"
    with pytest.raises(ConfigError) as err:
        parse_gate_file(
            text, source="g.toml"
        )  # gate check reads the file without the gates, by the same rule
    assert str(err.value) == f"g.toml: {message}"


def test_gate_check_reads_what_the_runner_reads():
    """One model of the gate file: gate check's (no gates imported) is the runner's before the gates
    check each gate's options against its Options model and fill in the owners it leaves out."""
    unchecked = parse_gate_file(ladder_text(), source="g.toml")
    ladder = parse_gate_text(ladder_text(), registry=registry())
    assert type(unchecked) is type(ladder)
    assert unchecked.allow_first_approval is ladder.allow_first_approval is True
    assert (unchecked.name, unchecked.order) == (ladder.name, ladder.order)
    assert [g.thresholds for g in unchecked.gates] == [g.thresholds for g in ladder.gates]
    assert [g.options.model_dump() for g in unchecked.gates] == [
        {k: v for k, v in g.options.model_dump().items() if k in u.options.model_dump()}
        for g, u in zip(ladder.gates, unchecked.gates, strict=True)]


def test_legacy_decision_is_readable(ws):
    """An ilgate.decision/1 file: rubber_stamp, no summary, no seal, digest over every key."""
    d = read_json(run(ws, ladder_text()).decision_path)
    legacy = {
        k: v for k, v in d.items() if k not in ("summary", "first_approval", "ledger", "signature", "digest")
    }
    legacy.update(
        format="ilgate.decision/1",
        rubber_stamp=True,
        rubber_stamp_reasons=["no baseline checkpoint: the candidate was not compared with anything"],
    )
    legacy["digest"] = digest_without(legacy)
    assert decision_digest(legacy) == legacy["digest"]
    old = read_decision(legacy)
    assert old.first_approval and old.decision == "promote" and old.signature is None
