"""The ledger: hash chain, idempotent appends, rollback target, status, and tamper detection."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from ilgate.errors import IntegrityError
from ilgate.ledger import GENESIS, Ledger, previous_approved


def decision(n: int, checkpoint: str, stage: str = "bc", task: str = "lift", ladder: str = "default"):
    return SimpleNamespace(decision="promote", digest=f"{n:064x}", ladder=ladder, task=task, stage=stage,
                           checkpoint_id=checkpoint, release_id="rel-1", run_id=f"run-{n}",
                           baseline_id=None, rubber_stamp=True, rollback_target=None)


@pytest.fixture
def ledger(tmp_path):
    led = Ledger(tmp_path / "manifests" / "ledger.jsonl")
    led.append_promotion(decision(1, "ckpt-a", "bc"), "reports/run-1/decision.json")
    led.append_promotion(decision(2, "ckpt-b", "chunked"), "reports/run-2/decision.json")
    led.append_promotion(decision(3, "ckpt-c", "act"), "reports/run-3/decision.json")
    return led


def test_chain(ledger):
    entries = ledger.entries()
    assert [e.seq for e in entries] == [0, 1, 2]
    assert entries[0].prev == GENESIS
    assert entries[1].prev == entries[0].digest and entries[2].prev == entries[1].digest
    assert len({e.digest for e in entries}) == 3


def test_append_is_idempotent(ledger):
    again = ledger.append_promotion(decision(2, "ckpt-b", "chunked"), "reports/run-2/decision.json")
    assert again.seq == 1 and len(ledger.entries()) == 3


def test_only_promotions_enter(ledger):
    with pytest.raises(ValueError, match="only a promote decision"):
        ledger.append_promotion(SimpleNamespace(decision="reject"), "x")


def test_previous_approved_and_status(ledger):
    ledger.append_promotion(decision(4, "ckpt-s", "bc", task="square"), "reports/run-4/decision.json")
    ledger.append_promotion(decision(5, "ckpt-o", "bc", ladder="other"), "reports/run-5/decision.json")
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
    with pytest.raises(IntegrityError, match="ledger.jsonl:2: entry digest does not match"):
        ledger.entries()


def test_removed_entry_breaks_the_chain(ledger):
    lines = _lines(ledger)
    ledger.path.write_text("\n".join([lines[0], lines[2]]) + "\n")
    with pytest.raises(IntegrityError, match="ledger.jsonl:2: chain broken"):
        ledger.entries()


def test_reordered_entries_break_the_chain(ledger):
    lines = _lines(ledger)
    ledger.path.write_text("\n".join([lines[1], lines[0], lines[2]]) + "\n")
    with pytest.raises(IntegrityError, match="chain broken"):
        ledger.entries()


def test_garbage_line(ledger):
    with open(ledger.path, "a") as f:
        f.write("{not json\n")
    with pytest.raises(IntegrityError, match="ledger.jsonl:4 is not a valid entry"):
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
    assert "rollback chain: ckpt-c -> ckpt-b -> ckpt-a" in text.stdout
    lines = _lines(ledger)
    ledger.path.write_text("\n".join(lines[1:]) + "\n")
    broken = runner.invoke(app, ["ladder", "status"])
    assert broken.exit_code == 1
    assert broken.stderr.startswith("Error: ledger ") and "chain broken" in broken.stderr
