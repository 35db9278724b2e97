"""`gate check` against the attempt log (issue 22): it reports the earlier attempts of the decision's
checkpoint, and a log with an attempt removed, reordered or edited is one `Error:` line, exit 1.

Runs are the runner's over scripted gates (tests/gates/fakes.py); `gate run` and `gate check` go
through the CLI in-process.
"""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from ilgate.attempts import AttemptLog
from ilgate.chain import GENESIS
from ilgate.cli import app
from ilgate.gates import runner as runner_mod
from ilgate.hashing import canonical_json, digest, file_sha256
from tests.gates.fakes import ladder_text, make_inputs, registry

CKPT = "ckpt-00000000000000c1"
cli = CliRunner()


def allowing(text: str, attempts: int) -> str:
    return text.replace('name = "test"', f'name = "test"\nattempts = {attempts}')


def reseeded(text: str, seed: int) -> str:
    return text.replace("seed = 0", f"seed = {seed}")


def decide(ws, text, key=None, candidate=CKPT, **kw):
    reg = registry()
    return runner_mod.run_gates(make_inputs(ws, text, reg, candidate_id=candidate), registry=reg,
                                signing_key=key, **kw)


def check(path, *args):
    return cli.invoke(app, ["gate", "check", str(path), *args])


def one_error(res) -> str:
    lines = res.stderr.splitlines()
    errors = [line for line in lines if line.startswith("Error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], res.stderr
    return errors[0]


def two_attempts(ws, key=None, allowed=3):
    """A rejected attempt, then a promoted second one under a reseeded gate file."""
    first = decide(ws, allowing(ladder_text(sim=0.1), allowed), key)
    gate_file = file_sha256(ws.gate_file)
    second = decide(ws, allowing(reseeded(ladder_text(), 7), allowed), key)
    assert (first.decision, second.decision) == ("reject", "promote")
    return first, second, gate_file


def lines_of(ws) -> list[dict]:
    return [json.loads(line) for line in ws.attempts.read_text().splitlines()]


def write_lines(ws, entries: list[dict], rechain: bool = False) -> None:
    """Write attempt entries back; ``rechain``: fix every seq, prev and digest, as someone who can
    write the workspace would."""
    prev = GENESIS
    for seq, entry in enumerate(entries):
        if rechain:
            entry.update(seq=seq, prev=prev)
            entry["digest"] = prev = digest({k: v for k, v in entry.items() if k != "digest"})
    ws.attempts.write_text("".join(canonical_json(e).decode() + "\n" for e in entries))


def test_gate_check_reports_the_earlier_attempts(ws):
    first, second, first_gate_file = two_attempts(ws)
    res = check(second.decision_path)
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines()[1:] == [
        "attempt 2 of the 3 allowed; earlier attempts:",
        f"  {first.run_id}  reject  gate file {first_gate_file[:12]}  episodes: simulation 3"]
    payload = json.loads(check(second.decision_path, "--json").stdout)
    assert payload["attempt"] == {
        "number": 2, "allowed": 3, "seq": 1,
        "earlier": [{"run_id": first.run_id, "decision": "reject", "seq": 0,
                     "gate_file_sha256": first_gate_file, "episodes": {"simulation": 3}}]}
    # A first attempt has no earlier ones: the output is the one line it always was.
    alone = check(first.decision_path)
    assert alone.exit_code == 3 and len(alone.stdout.splitlines()) == 1
    assert json.loads(check(first.decision_path, "--json").stdout)["attempt"]["earlier"] == []
    assert check(second.decision_path, "--require-attempts").exit_code == 0


def test_gate_run_past_the_allowed_attempts_is_refused_through_the_cli(ws, monkeypatch):
    reg = registry()
    monkeypatch.setattr(runner_mod, "GATES", reg)
    inputs = {}
    monkeypatch.setattr(runner_mod, "load_inputs", lambda ws_, ckpt, base, gates: inputs["now"])
    inputs["now"] = make_inputs(ws, ladder_text(sim=0.1), reg)
    assert cli.invoke(app, ["gate", "run", "--checkpoint", CKPT]).exit_code == 3
    first = AttemptLog(ws.attempts).entries()[0].run_id
    inputs["now"] = make_inputs(ws, reseeded(ladder_text(), 7), reg)  # every gate passes now
    res = cli.invoke(app, ["gate", "run", "--checkpoint", CKPT])
    assert res.exit_code == 3
    assert f"attempt:  2 of the 1 allowed for {CKPT}; earlier: {first} (reject)" in res.stdout
    reason = (f"attempt 2 of the 1 this gate file allows for {CKPT}: earlier attempts {first} (reject) "
              "(gating one checkpoint again until it passes is not evidence: train another, or allow "
              "more with [ladder] attempts)")
    assert one_error(res) == f"Error: decision reject: {reason}"
    second = AttemptLog(ws.attempts).entries()[1]
    decision = ws.root / second.decision_path
    assert (second.attempt, second.decision) == (2, "reject")
    refused = check(decision)
    assert refused.exit_code == 3
    assert one_error(refused) == f"Error: decision {second.run_id} is reject: {reason}"


def _remove_first(ws, entries):
    write_lines(ws, entries[1:])


def _swap(ws, entries):
    write_lines(ws, [entries[1], entries[0]])


def _edit_first(ws, entries):
    entries[0]["decision"] = "promote"
    write_lines(ws, entries)


def _remove_first_rechained(ws, entries):
    write_lines(ws, entries[1:], rechain=True)


def _remove_first_and_renumber(ws, entries):
    """A consistent log of one attempt: only the decision's own record still says there were two."""
    entries[1]["attempt"] = 1
    write_lines(ws, entries[1:], rechain=True)


def _swap_rechained(ws, entries):
    write_lines(ws, [entries[1], entries[0]], rechain=True)


def _remove_own(ws, entries):
    write_lines(ws, entries[:1])


BROKEN = ("attempt log {log}:1 (entry 0): chain broken, prev {prev1} is not the digest of the entry "
          "before it (000000000000)")
MISCOUNTED = ("attempt log {log} entry 0: run {second} is recorded as attempt 2 of {ckpt}, the entries "
              "before it make it attempt 1 (an attempt was removed, inserted or reordered)")


@pytest.mark.parametrize("tamper, message", [
    (_remove_first, BROKEN),
    (_swap, BROKEN),
    (_edit_first, "attempt log {log}:1 (entry 0): entry digest does not match its content (edited after it "
                  "was written)"),
    (_remove_first_rechained, MISCOUNTED),
    (_swap_rechained, MISCOUNTED),
    (_remove_first_and_renumber,
     "the decision is attempt 2 of {ckpt}, the attempt log holds 0 earlier attempt(s) of it before run "
     "{second}: an attempt entry was removed, inserted or reordered; attempt entry 0 names another attempt "
     "number than the decision"),
    (_remove_own, "run {second} (attempt 2 of {ckpt}) is not in the attempt log manifests/attempts.jsonl: "
                  "its entry was removed, or the log rewritten"),
], ids=["removed", "reordered", "edited", "removed-rechained", "reordered-rechained", "removed-renumbered",
        "own-entry-removed"])
def test_a_tampered_attempt_log_fails_gate_check_with_one_line(ws, tamper, message):
    first, second, _ = two_attempts(ws)
    entries = lines_of(ws)
    tamper(ws, entries)
    res = check(second.decision_path)
    assert res.exit_code == 1
    assert one_error(res) == "Error: " + message.format(log=ws.attempts, prev1=lines_of(ws)[0]["prev"][:12],
                                                       second=second.run_id, ckpt=CKPT)


def test_an_attempt_appended_at_a_ledger_head_the_ledger_lost(ws):
    decide(ws, ladder_text(), candidate="ckpt-00000000000000c2")  # ledger entry 0
    out = decide(ws, reseeded(ladder_text(), 7))  # its attempt appended at that head
    ws.ledger.write_text("")  # the ledger rewritten without it
    res = check(out.decision_path)
    assert res.exit_code == 1
    head = AttemptLog(ws.attempts).entries()[1].ledger_head
    assert (f"attempt entry 1 was appended at ledger head {head[:12]}, which manifests/ledger.jsonl no "
            "longer holds (the ledger truncated or rewritten)") in one_error(res)


def test_signed_attempts_verify_with_the_trusted_key(ws, keys):
    _, second, _ = two_attempts(ws, keys["ci"])
    res = check(second.decision_path, "--trusted-keys", keys["trusted"])
    assert res.exit_code == 0, res.output
    assert f"signed by {keys['ci'].key_id}" in res.stdout and "attempt 2 of the 3 allowed" in res.stdout
    # Relabelled (a reject as a promote) and re-chained: the chain holds, the signature does not.
    entries = lines_of(ws)
    entries[0]["decision"] = "promote"
    write_lines(ws, entries, rechain=True)
    bad = check(second.decision_path, "--trusted-keys", keys["trusted"])
    assert bad.exit_code == 1
    assert one_error(bad) == (
        f"Error: the decision's earlier attempts of {CKPT} ({entries[0]['run_id']} reject at entry 0) are "
        f"not the attempt log's ({entries[0]['run_id']} promote at entry 0); attempt entry 0 ({CKPT}): the "
        f"entry's signature by "
        f"{keys['ci'].key_id} does not match its content; attempt entry 1 ({CKPT}): the entry's signature "
        f"by {keys['ci'].key_id} does not match its content")


def test_ladder_status_shows_the_attempts_each_checkpoint_used(ws):
    first, second, _ = two_attempts(ws)
    other = decide(ws, ladder_text(sim=0.1), candidate="ckpt-00000000000000c2")
    res = cli.invoke(app, ["ladder", "status"])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert lines[lines.index("attempt log: 3 entries (0 signed), chain intact") + 1:] == [
        f"  test / lift  {CKPT}  attempts used 2/3  ({first.run_id} reject, {second.run_id} promote)",
        f"  test / lift  ckpt-00000000000000c2  attempts used 1/1  ({other.run_id} reject)"]
    status = json.loads(cli.invoke(app, ["ladder", "status", "--json"]).stdout)
    assert [(c["checkpoint_id"], c["used"], c["allowed"]) for c in status["attempts"]["checkpoints"]] == [
        (CKPT, 2, 3), ("ckpt-00000000000000c2", 1, 1)]
