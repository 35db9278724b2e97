"""The attempt log (issue 22): every recorded gate run of a checkpoint counted, rejects included,
so gating one checkpoint again with fresh seeds until it passes shows — and is refused.

The runs are the runner's over scripted gates (tests/gates/fakes.py): no simulator, a second each.
"""

from __future__ import annotations

import json

import pytest

from ilgate.attempts import AttemptLog, attempt_at
from ilgate.chain import GENESIS
from ilgate.decision import read_decision
from ilgate.errors import IlgateWarning, IntegrityError
from ilgate.gate_file import parse_gate_file
from ilgate.gates.runner import run_gates
from ilgate.hashing import canonical_json, digest, file_sha256, short_id
from ilgate.ledger import Ledger, verify_signatures
from ilgate.signing import generate_key, load_signing_key, load_trusted_keys, write_trusted_keys
from tests.gates.fakes import ladder_text, make_inputs, make_workspace, read_json, registry

CKPT = "ckpt-00000000000000c1"


@pytest.fixture
def ws(tmp_path):
    return make_workspace(tmp_path / "ws")


def run(ws, text, candidate=CKPT, **kw):
    reg = registry()
    return run_gates(make_inputs(ws, text, reg, candidate_id=candidate), registry=reg, **kw)


def reseeded(text: str, seed: int) -> str:
    """The gate file with the simulation gate's first seed moved: the fresh-seed retry."""
    assert "seed = 0" in text
    return text.replace("seed = 0", f"seed = {seed}")


def allowing(text: str, attempts: int) -> str:
    return text.replace('name = "test"', f'name = "test"\nattempts = {attempts}')


def test_a_reject_is_recorded_as_an_attempt(ws):
    out = run(ws, ladder_text(sim=0.1))
    assert out.decision == "reject" and not Ledger(ws.ledger).entries()  # no promotion ...
    (entry,) = AttemptLog(ws.attempts).entries()  # ... but an attempt
    d = read_json(out.decision_path)
    assert (entry.seq, entry.prev, entry.ledger_head) == (0, GENESIS, GENESIS)
    assert (entry.run_id, entry.decision, entry.decision_digest) == (out.run_id, "reject", d["digest"])
    assert (entry.checkpoint_id, entry.ladder, entry.task, entry.stage) == (CKPT, "test", "lift", "bc")
    assert (entry.attempt, entry.attempts_allowed) == (1, 1)
    assert entry.gate_file_digest == file_sha256(ws.gate_file)
    assert entry.report_digest == d["report"]["digest"]
    assert entry.run_options == {"only": None, "episodes": None, "keep_going": False}
    # The fake release produced seeds 0, 1, 2 and 5: the held-out seeds from 0 start at 3.
    seeds = {"simulation": {"first_seed": 3, "episodes": 3}}
    assert {g: s.model_dump() for g, s in entry.seeds.items()} == seeds
    assert entry.signature is None and entry.decision_path == f"reports/{out.run_id}/decision.json"
    report = read_json(out.report_path)
    record = {"number": 1, "allowed": 1, "earlier": [], "seeds": seeds}
    assert report["attempt"] == d["attempt"] == record
    # Hashed in the report, but not an input: the run id is still the digest of the inputs.
    assert "attempt" not in report["inputs"] and out.run_id == short_id("run", digest(report["inputs"]))


def test_a_fresh_seed_is_the_next_attempt_and_rejected_though_every_gate_passes(ws):
    first = run(ws, ladder_text(sim=0.1))
    first_gate_file = file_sha256(ws.gate_file)
    retry = run(ws, reseeded(ladder_text(), 7))
    assert retry.run_id != first.run_id
    assert [r.status.value for r in retry.results] == ["pass"] * 3
    assert retry.decision == "reject" and not Ledger(ws.ledger).entries()
    d = read_json(retry.decision_path)
    assert d["blocking"] == [
        f"attempt 2 of the 1 this gate file allows for {CKPT}: earlier attempts {first.run_id} (reject) "
        "(gating one checkpoint again until it passes is not evidence: train another, or allow more with "
        "[ladder] attempts)"]
    assert d["summary"] == f"reject — {d['blocking'][0]}"
    assert d["attempt"]["earlier"] == [{"run_id": first.run_id, "decision": "reject", "seq": 0,
                                        "gate_file_sha256": first_gate_file}]
    assert d["attempt"]["seeds"] == {"simulation": {"first_seed": 7, "episodes": 3}}
    entries = AttemptLog(ws.attempts).entries()
    assert [(e.run_id, e.attempt, e.decision) for e in entries] == [(first.run_id, 1, "reject"),
                                                                     (retry.run_id, 2, "reject")]
    assert entries[0].gate_file_digest != entries[1].gate_file_digest  # each names the gate file it used
    # --episodes is a fresh design too, and so is the next attempt.
    third = run(ws, ladder_text(), episodes=5)
    assert third.attempt is not None and third.attempt.number == 3 and third.decision == "reject"


def test_an_identical_rerun_is_the_same_attempt(ws):
    first = run(ws, ladder_text())
    again = run(ws, ladder_text())
    assert again.run_id == first.run_id and again.decision == first.decision == "promote"
    assert again.attempt == first.attempt and again.attempt is not None and again.attempt.number == 1
    assert len(AttemptLog(ws.attempts).entries()) == 1 and len(Ledger(ws.ledger).entries()) == 1


def test_the_attempts_a_gate_file_allows(ws):
    assert parse_gate_file(ladder_text()).attempts == 1
    assert parse_gate_file(allowing(ladder_text(), 3)).attempts == 3
    run(ws, allowing(ladder_text(sim=0.1), 3))
    retry = run(ws, allowing(reseeded(ladder_text(), 7), 3))
    assert retry.decision == "promote" and retry.attempt is not None
    assert (retry.attempt.number, retry.attempt.allowed) == (2, 3)
    (entry,) = Ledger(ws.ledger).entries()
    assert entry.run_id == retry.run_id
    # The attempt was appended before the promotion, at the ledger's head then: the chains are bound.
    assert AttemptLog(ws.attempts).entries()[-1].ledger_head == GENESIS


def test_attempts_are_counted_per_checkpoint_over_any_gate_file(ws):
    run(ws, ladder_text(sim=0.1))
    other = run(ws, reseeded(ladder_text(), 7), candidate="ckpt-00000000000000c2")
    assert other.decision == "promote" and other.attempt is not None and other.attempt.number == 1
    entries = AttemptLog(ws.attempts).entries()
    assert attempt_at(entries, "test", "lift", CKPT, "run-new")[0] == 2
    assert attempt_at(entries, "test", "lift", "ckpt-00000000000000c2", other.run_id)[0] == 1
    assert attempt_at(entries, "test", "lift", "ckpt-00000000000000c3", "run-new") == (1, [])


def test_an_unrecorded_run_is_no_attempt(ws):
    out = run(ws, ladder_text(), record=False)
    assert out.attempt is None and not ws.attempts.exists()
    assert "attempt" not in read_json(out.report_path) and "attempt" not in read_json(out.decision_path)


def test_signed_attempt_entries_verify_with_the_trusted_key(ws, tmp_path):
    write_trusted_keys(tmp_path / "trusted.json", [generate_key(tmp_path / "ci.pem")])
    trusted = load_trusted_keys(tmp_path / "trusted.json")
    key = load_signing_key(tmp_path / "ci.pem")
    run(ws, ladder_text(sim=0.1), signing_key=key)
    run(ws, reseeded(ladder_text(), 7), signing_key=key)
    entries = AttemptLog(ws.attempts).entries()
    assert all(e.signature is not None and e.signature.key_id == key.key_id for e in entries)
    assert verify_signatures(entries, trusted, what="attempt entry") == []
    # An unsigned re-run of a signed attempt adds nothing; a signed re-run of an unsigned one adds
    # its signed entry, with the same number (and the unsigned one after signed ones is named).
    run(ws, reseeded(ladder_text(), 7))
    assert len(AttemptLog(ws.attempts).entries()) == 2
    other = run(ws, ladder_text(), candidate="ckpt-00000000000000c2")
    again = run(ws, ladder_text(), candidate="ckpt-00000000000000c2", signing_key=key)
    entries = AttemptLog(ws.attempts).entries()
    assert [(e.run_id, e.attempt, e.signature is not None) for e in entries[2:]] == [
        (other.run_id, 1, False), (again.run_id, 1, True)]
    assert verify_signatures(entries, trusted, what="attempt entry") == [
        "attempt entry 2 (ckpt-00000000000000c2) is unsigned, after entry 1 was signed"]
    # A signature covers the attempt number: relabel it, re-chain, and it no longer verifies.
    lines = [json.loads(line) for line in ws.attempts.read_text().splitlines()][:2]
    lines[1]["attempts_allowed"] = 2
    prev = GENESIS
    for entry in lines:
        entry.update(prev=prev)
        entry["digest"] = prev = digest({k: v for k, v in entry.items() if k != "digest"})
    ws.attempts.write_text("".join(canonical_json(e).decode() + "\n" for e in lines))
    assert verify_signatures(AttemptLog(ws.attempts).entries(), trusted, what="attempt entry") == [
        f"attempt entry 1 ({CKPT}): the entry's signature by {key.key_id} does not match its content"]


def test_an_attempt_recorded_meanwhile_makes_a_run_stale(ws, tmp_path):
    """Two runs of one checkpoint at once: each read "attempt 1"; the second to append is refused."""
    mine = read_decision(read_json(run(ws, ladder_text(sim=0.1)).decision_path))
    theirs = run(make_workspace(tmp_path / "ws2"), reseeded(ladder_text(sim=0.1), 9))
    log = AttemptLog(tmp_path / "attempts.jsonl")
    log.record(read_decision(read_json(theirs.decision_path)), "elsewhere", GENESIS)
    with pytest.raises(IntegrityError, match=r"was decided as attempt 1 of ckpt-00000000000000c1, but the "
                                             r"attempt log now makes it attempt 2 .*: run the gates again"):
        log.record(mine, "here", GENESIS)
    assert len(log.entries()) == 1


def test_a_rechained_log_missing_an_attempt_fails_the_counting_rule(ws):
    run(ws, ladder_text(sim=0.1))
    run(ws, reseeded(ladder_text(), 7))
    lines = [json.loads(line) for line in ws.attempts.read_text().splitlines()][1:]  # the first removed
    for entry in lines:
        entry.update(seq=0, prev=GENESIS)
        entry["digest"] = digest({k: v for k, v in entry.items() if k != "digest"})
    ws.attempts.write_text("".join(canonical_json(e).decode() + "\n" for e in lines))
    with pytest.raises(IntegrityError) as err:
        AttemptLog(ws.attempts).entries()
    assert str(err.value) == (
        f"attempt log {ws.attempts} entry 0: run {lines[0]['run_id']} is recorded as attempt 2 of {CKPT}, "
        "the entries before it make it attempt 1 (an attempt was removed, inserted or reordered)")


def test_a_torn_attempt_line_is_set_aside_by_the_next_recorded_run(ws):
    run(ws, ladder_text(sim=0.1))
    with open(ws.attempts, "ab") as f:
        f.write(b'{"seq": 1, "prev": "ab')  # a crash mid-append
    with pytest.warns(IlgateWarning, match="its last line is torn"):
        assert len(AttemptLog(ws.attempts).entries()) == 1
    with pytest.warns(IlgateWarning, match=r"set aside as attempts\.jsonl\.torn-"):
        retry = run(ws, reseeded(ladder_text(), 7))
    assert retry.attempt is not None and retry.attempt.number == 2
    assert [e.attempt for e in AttemptLog(ws.attempts).entries()] == [1, 2]
    assert len(list(ws.manifests.glob("attempts.jsonl.torn-*"))) == 1
