"""The ledger: hash chain, idempotent appends, rollback target, status, and tamper detection."""

from __future__ import annotations

import json

import pytest

from ilgate.decision import FORMAT, Decision, decision_digest
from ilgate.errors import IlgateWarning, IntegrityError
from ilgate.hashing import canonical_json, digest, digest_without
from ilgate.ledger import GENESIS, Ledger, previous_approved, verify_signatures
from ilgate.signing import generate_key, load_signing_key, load_trusted_keys, write_trusted_keys


def decision(n: int, checkpoint: str, stage: str = "bc", task: str = "lift", ladder: str = "default",
             verdict: str = "promote", after: Ledger | None = None) -> Decision:
    """A real (if small) decision: what the ledger reads of it, and what its signature covers.
    ``after``: the ledger it is made against (its rollback target is that ledger's rule)."""
    previous = previous_approved(after, ladder, task, checkpoint) if after is not None else None
    inputs = {"processor": {"id": "proc-1"}, "gate_file": {"sha256": "g" * 64}}
    body = dict(
        format=FORMAT,
        run_id=f"run-{n}",
        decision=verdict,
        first_approval=True,
        ladder=ladder,
        task=task,
        stage=stage,
        checkpoint_id=checkpoint,
        release_id="rel-1",
        baseline_id=None,
        gates=[],
        failed_thresholds=[],
        not_evaluated=[],
        blocking=[],
        rollback_target=previous.as_rollback() if previous else None,
        inputs=inputs,
        inputs_digest=digest(inputs),
        report={"path": f"reports/run-{n}/report.json", "digest": f"{n:064x}"},
        rendered={},
        summary="",
    )
    return Decision.model_validate({**body, "digest": decision_digest(body)})


@pytest.fixture
def ledger(tmp_path):
    led = Ledger(tmp_path / "manifests" / "ledger.jsonl")
    led.append_promotion(decision(1, "ckpt-a", "bc", after=led), "reports/run-1/decision.json")
    led.append_promotion(decision(2, "ckpt-b", "chunked", after=led), "reports/run-2/decision.json")
    led.append_promotion(decision(3, "ckpt-c", "act", after=led), "reports/run-3/decision.json")
    return led


def test_chain(ledger):
    entries = ledger.entries()
    assert [e.seq for e in entries] == [0, 1, 2]
    assert entries[0].prev == GENESIS
    assert entries[1].prev == entries[0].digest and entries[2].prev == entries[1].digest
    assert len({e.digest for e in entries}) == 3


def test_append_is_idempotent(ledger):
    original = ledger.find(ledger.entries()[1].decision_digest)
    first_only = Ledger(ledger.path.with_name("first.jsonl"))
    first_only.path.write_text(ledger.path.read_text().splitlines()[0] + "\n")
    again = ledger.append_promotion(decision(2, "ckpt-b", "chunked", after=first_only),
                                    "reports/run-2/decision.json")
    assert again == original and again.seq == 1 and len(ledger.entries()) == 3


def test_only_promotions_enter(ledger):
    with pytest.raises(ValueError, match="only a promote decision"):
        ledger.append_promotion(decision(9, "ckpt-r", verdict="reject", after=ledger), "x")


def test_previous_approved_and_status(ledger):
    ledger.append_promotion(
        decision(4, "ckpt-s", "bc", task="square", after=ledger), "reports/run-4/decision.json"
    )
    ledger.append_promotion(
        decision(5, "ckpt-o", "bc", ladder="other", after=ledger), "reports/run-5/decision.json"
    )
    assert previous_approved(ledger, "default", "lift", None).checkpoint_id == "ckpt-c"
    assert previous_approved(ledger, "default", "lift", "ckpt-c").checkpoint_id == "ckpt-b"
    assert previous_approved(ledger, "default", "square", "ckpt-s") is None
    assert previous_approved(ledger, "other", "lift", None).checkpoint_id == "ckpt-o"  # ladder and task
    target = previous_approved(ledger, "default", "lift", "ckpt-c").as_rollback()
    assert (target.checkpoint_id, target.stage, target.ledger_seq) == ("ckpt-b", "chunked", 1)
    status = ledger.status()
    lift = next(lad for lad in status["ladders"] if lad["task"] == "lift")
    assert {k: v["checkpoint_id"] for k, v in lift["rungs"].items()} == {
        "bc": "ckpt-a", "chunked": "ckpt-b", "act": "ckpt-c"}
    assert lift["chain"] == ["ckpt-c", "ckpt-b", "ckpt-a"]
    assert lift["current"] == "ckpt-c" and lift["rollback_target"] == "ckpt-b"
    assert status["entries"] == 5 and status["head"] == ledger.entries()[-1].digest


def _lines(ledger):
    return ledger.path.read_text().splitlines()


def test_edited_entry_is_caught(ledger):
    lines = _lines(ledger)
    entry = json.loads(lines[1])
    entry["checkpoint_id"] = "ckpt-evil"
    lines[1] = json.dumps(entry)
    ledger.path.write_text("\n".join(lines) + "\n")
    with pytest.raises(IntegrityError, match="ledger.jsonl:2 \\(entry 1\\): entry digest does not match"):
        ledger.entries()


def test_removed_entry_breaks_the_chain(ledger):
    lines = _lines(ledger)
    ledger.path.write_text("\n".join([lines[0], lines[2]]) + "\n")
    with pytest.raises(IntegrityError, match="ledger.jsonl:2 \\(entry 1\\): chain broken"):
        ledger.entries()


def test_reordered_entries_break_the_chain(ledger):
    lines = _lines(ledger)
    ledger.path.write_text("\n".join([lines[1], lines[0], lines[2]]) + "\n")
    with pytest.raises(IntegrityError, match="chain broken"):
        ledger.entries()


def test_garbage_line(ledger):
    with open(ledger.path, "a") as f:
        f.write("{not json\n")
    with pytest.raises(IntegrityError, match="ledger.jsonl:4 \\(entry 3\\) is not a valid entry"):
        ledger.entries()


def test_ladder_status_cli(ledger, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from ilgate.cli import app
    from ilgate.workspace import init_workspace

    init_workspace(tmp_path)
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    out = runner.invoke(app, ["ladder", "status", "--json"])
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["ladders"][0]["chain"] == ["ckpt-c", "ckpt-b", "ckpt-a"]
    text = runner.invoke(app, ["ladder", "status"])
    assert text.stdout.splitlines()[:2] == ["ledger: 3 entries (0 signed, 3 unsigned), chain intact",
                                            f"head: {ledger.entries()[-1].digest}"]
    assert "rollback chain: ckpt-c -> ckpt-b -> ckpt-a" in text.stdout
    assert (
        "  bc               ckpt-a  (run run-1, first approval: value bounds only, no baseline, unsigned)"
        in text.stdout
    )
    lines = _lines(ledger)
    ledger.path.write_text("\n".join(lines[1:]) + "\n")
    broken = runner.invoke(app, ["ladder", "status"])
    assert broken.exit_code == 1
    assert broken.stderr.startswith("Error: ledger ") and "chain broken" in broken.stderr


# ---- entries written before first approvals and signatures ---------------------------------
def _legacy_line(seq: int, prev: str, checkpoint: str) -> str:
    body = {"seq": seq, "prev": prev, "ladder": "default", "task": "lift", "stage": "bc",
            "checkpoint_id": checkpoint, "release_id": "rel-1", "run_id": f"run-{seq}",
            "decision_digest": f"{seq + 100:064x}", "decision_path": f"reports/run-{seq}/decision.json",
            "baseline_id": None, "rubber_stamp": True, "rollback_target": None}
    return canonical_json({**body, "digest": digest(body)}).decode()


def test_legacy_entries_stay_readable_unsigned_and_chain_on(tmp_path):
    led = Ledger(tmp_path / "ledger.jsonl")
    first = _legacy_line(0, GENESIS, "ckpt-old")
    led.path.write_text(first + "\n" + _legacy_line(1, digest_without(json.loads(first)), "ckpt-old2") + "\n")
    old = led.entries()
    assert [e.checkpoint_id for e in old] == ["ckpt-old", "ckpt-old2"]
    assert old[0].first_approval and old[0].signature is None and old[0].statement() is None
    new = led.append_promotion(decision(1, "ckpt-new", after=led), "reports/run-1/decision.json")
    assert (new.seq, new.prev) == (2, old[1].digest) and led.status()["unsigned"] == 3


# ---- a torn last line -----------------------------------------------------------------------
def test_torn_last_line_is_reported_set_aside_and_never_blocks(ledger):
    intact = ledger.path.read_bytes()
    torn = b'{"seq":3,"prev":"ab'  # a crash mid-append
    ledger.path.write_bytes(intact + torn)
    with pytest.warns(IlgateWarning, match=r"ledger.jsonl: its last line is torn \(19 bytes"):
        assert [e.seq for e in ledger.entries()] == [0, 1, 2]
    assert ledger.torn_tail().data == torn and ledger.status()["torn_tail"].startswith("ledger ")
    with pytest.warns(IlgateWarning, match="set aside as ledger.jsonl.torn-"):
        entry = ledger.append_promotion(decision(4, "ckpt-d", after=ledger), "reports/run-4/decision.json")
    assert entry.seq == 3
    aside = list(ledger.path.parent.glob("ledger.jsonl.torn-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == torn  # kept, never silently dropped
    assert ledger.path.read_bytes().startswith(intact) and ledger.torn_tail() is None
    assert [e.seq for e in ledger.entries()] == [0, 1, 2, 3]


def test_zero_filled_tail_is_torn_too(ledger):
    ledger.path.write_bytes(ledger.path.read_bytes() + b"\x00" * 40 + b"\n")
    with pytest.warns(IlgateWarning, match="torn"):
        assert len(ledger.entries()) == 3
    with pytest.warns(IlgateWarning, match="set aside"):
        assert (
            ledger.append_promotion(decision(4, "ckpt-d", after=ledger), "reports/run-4/decision.json").seq
            == 3
        )


def test_an_entry_that_lost_only_its_newline_is_kept(ledger):
    ledger.path.write_bytes(ledger.path.read_bytes().rstrip(b"\n"))
    assert len(ledger.entries()) == 3 and ledger.torn_tail() is None
    assert (
        ledger.append_promotion(decision(4, "ckpt-d", after=ledger), "reports/run-4/decision.json").seq == 3
    )
    assert len(ledger.entries()) == 4


def test_a_complete_but_edited_last_line_is_not_torn(ledger):
    lines = _lines(ledger)
    entry = json.loads(lines[2])
    entry["checkpoint_id"] = "ckpt-evil"
    ledger.path.write_text("\n".join([*lines[:2], json.dumps(entry)]))  # no newline: still not a torn write
    with pytest.raises(IntegrityError, match="entry digest does not match"):
        ledger.entries()


# ---- signatures -------------------------------------------------------------------------------
@pytest.fixture
def keys(tmp_path):
    pub = generate_key(tmp_path / "keys" / "ci.pem")
    generate_key(tmp_path / "keys" / "other.pem")
    write_trusted_keys(tmp_path / "trusted.json", [pub])
    return {"key": load_signing_key(tmp_path / "keys" / "ci.pem"),
            "other": load_signing_key(tmp_path / "keys" / "other.pem"),
            "trusted": load_trusted_keys(tmp_path / "trusted.json")}


@pytest.fixture
def signed(tmp_path, keys):
    led = Ledger(tmp_path / "signed" / "ledger.jsonl")
    for n, ckpt in enumerate(("ckpt-a", "ckpt-b", "ckpt-c")):
        led.append_promotion(decision(n, ckpt, after=led), f"reports/run-{n}/decision.json", keys["key"])
    return led


def _rechain(lines: list[str]) -> str:
    """What anyone with write access can do: fix every seq, prev and digest after an edit."""
    out, prev = [], GENESIS
    for seq, line in enumerate(lines):
        entry = {k: v for k, v in json.loads(line).items() if k != "digest"}
        entry.update(seq=seq, prev=prev)
        prev = digest(entry)
        out.append(canonical_json({**entry, "digest": prev}).decode())
    return "\n".join(out) + "\n"


def test_signed_entries_verify(signed, keys):
    entries = signed.entries()
    assert all(e.signature.key_id == keys["key"].key_id for e in entries)
    assert verify_signatures(entries, keys["trusted"]) == []


def test_a_rechained_ledger_passes_the_chain_but_not_the_signatures(signed, keys):
    lines = _lines(signed)
    signed.path.write_text(_rechain([lines[0], lines[2]]))  # entry 1 removed, the rest re-chained
    entries = signed.entries()  # the hash chain alone cannot tell
    assert [e.checkpoint_id for e in entries] == ["ckpt-a", "ckpt-c"]
    assert verify_signatures(entries, keys["trusted"]) == [
        "ledger entry 1 (ckpt-c): the entry's signature by "
        f"{keys['key'].key_id} does not match its content"]


def test_unsigned_after_signed_and_unknown_key(signed, keys):
    signed.append_promotion(decision(7, "ckpt-u", after=signed), "reports/run-7/decision.json")  # no key
    signed.append_promotion(decision(8, "ckpt-o", after=signed), "reports/run-8/decision.json", keys["other"])
    assert verify_signatures(signed.entries(), keys["trusted"]) == [
        "ledger entry 3 (ckpt-u) is unsigned, after entry 2 was signed",
        f"ledger entry 4 (ckpt-o): the entry is signed by {keys['other'].key_id}, which is not a trusted key"]


def test_an_unsigned_record_is_signed_when_recorded_again_with_a_key(tmp_path, keys):
    led = Ledger(tmp_path / "ledger.jsonl")
    d = decision(1, "ckpt-a")
    assert led.append_promotion(d, "p").signature is None
    again = led.append_promotion(d, "p", keys["key"])
    assert again.seq == 1 and again.signature is not None
    assert led.append_promotion(d, "p", keys["key"]) == again == led.find(d.digest)  # idempotent from here


def test_a_nul_inside_the_newest_complete_entry_is_corruption_not_a_torn_write(ledger):
    # Issue 19 #5: one NUL byte in the newest complete line was read as a torn write, so the next
    # promotion moved the genuine entry aside and reused its sequence number.
    lines = _lines(ledger)
    damaged = lines[2][:10] + "\x00" + lines[2][11:]
    ledger.path.write_bytes(("\n".join([*lines[:2], damaged]) + "\n").encode())
    before = ledger.path.read_bytes()
    with pytest.raises(IntegrityError, match=r"ledger\.jsonl:3 \(entry 2\) is not a valid entry"):
        ledger.entries()
    with pytest.raises(IntegrityError, match=r"ledger\.jsonl:3"):
        ledger.torn_tail()  # no tail to set aside: the read refuses the ledger
    with pytest.raises(IntegrityError, match=r"ledger\.jsonl:3 \(entry 2\)"):
        ledger.append_promotion(decision(4, "ckpt-d"), "reports/run-4/decision.json")
    assert ledger.path.read_bytes() == before  # nothing appended, moved aside or renumbered
    assert not list(ledger.path.parent.glob("ledger.jsonl.torn-*"))


def test_ladder_status_refuses_a_nul_in_the_newest_entry(ledger, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from ilgate.cli import app
    from ilgate.workspace import init_workspace

    init_workspace(tmp_path)
    monkeypatch.chdir(tmp_path)
    lines = _lines(ledger)
    ledger.path.write_bytes(("\n".join([*lines[:2], lines[2][:10] + "\x00" + lines[2][11:]]) + "\n").encode())
    out = CliRunner().invoke(app, ["ladder", "status"])
    assert out.exit_code == 1 and "torn" not in out.output
    assert (
        out.stderr.startswith("Error: ledger ")
        and "ledger.jsonl:3 (entry 2) is not a valid entry" in out.stderr
    )
    assert len(out.stderr.strip().splitlines()) == 1
