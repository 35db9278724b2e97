"""`gate check` against someone who can write the workspace: forged decisions, edited reports,
re-chained and truncated ledgers, a lax gate file, first approvals, unknown keys, a torn ledger.

Each attack is done the way issue 11 reproduced it: every unkeyed digest recomputed, the ledger
re-chained. What the digests alone cannot catch, the re-derivation or the signature does; what
neither can (a consistent forgery without --trusted-keys, a removed newest entry without
--ledger-head) is pinned here too, so the limits stay the documented ones.
"""

from __future__ import annotations

import json
from xml.etree import ElementTree as ET

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.decision import build_decision, decision_digest
from ilgate.gates import runner as runner_mod
from ilgate.hashing import canonical_json, digest, digest_without
from ilgate.ledger import GENESIS, Ledger
from ilgate.report.build import report_digest
from ilgate.report.verify import UNAUTHENTICATED
from tests.gates.fakes import ladder_text, make_inputs, read_json, registry

cli = CliRunner()


def decide(ws, text, key=None, candidate="ckpt-00000000000000c1", baseline=False, **kw):
    reg = registry()
    inputs = make_inputs(ws, text, reg, candidate_id=candidate, baseline=baseline)
    return runner_mod.run_gates(inputs, registry=reg, signing_key=key, **kw)


def check(path, *args):
    return cli.invoke(app, ["gate", "check", str(path), *args])


def error_line(res) -> str:
    return next(line for line in res.stderr.splitlines() if line.startswith("Error: "))


# ---- what an attacker does ----------------------------------------------------------------
def write(path, payload):
    path.write_text(json.dumps(payload))


def append_entry(ws, d: dict, signature=None) -> None:
    """A ledger line for decision ``d`` with a correct seq, prev and digest (re-chained)."""
    entries = Ledger(ws.ledger).entries()
    body = {
        "seq": len(entries),
        "prev": entries[-1].digest if entries else GENESIS,
        "ladder": d["ladder"],
        "task": d["task"],
        "stage": d["stage"],
        "checkpoint_id": d["checkpoint_id"],
        "release_id": d["release_id"],
        "run_id": d["run_id"],
        "decision_digest": d["digest"],
        "decision_path": f"reports/{d['run_id']}/decision.json",
        "baseline_id": d["baseline_id"],
        "first_approval": d["first_approval"],
        "rollback_target": None,
        "processor_id": d["inputs"]["processor"]["id"],
        "gate_file_digest": d["inputs"]["gate_file"]["sha256"],
        "report_digest": d["report"]["digest"],
        "signature": signature,
    }
    with open(ws.ledger, "a") as f:
        f.write(canonical_json({**body, "digest": digest(body)}).decode() + "\n")


def rechain(ws, keep) -> None:
    """Keep the ledger lines at positions ``keep``; fix every seq, prev and digest."""
    lines = ws.ledger.read_text().splitlines()
    out, prev = [], GENESIS
    for seq, i in enumerate(keep):
        entry = {k: v for k, v in json.loads(lines[i]).items() if k != "digest"}
        entry.update(seq=seq, prev=prev)
        prev = digest(entry)
        out.append(canonical_json({**entry, "digest": prev}).decode())
    ws.ledger.write_text("\n".join(out) + "\n")


def rechain_attempts(ws, edit) -> None:
    """Rewrite every attempt-log entry with ``edit`` (a dict in, the dict to keep out, or None to
    drop it) and fix every seq, prev and digest: the attempt log is re-chained like the ledger."""
    out, prev = [], GENESIS
    for line in ws.attempts.read_text().splitlines():
        entry = edit({k: v for k, v in json.loads(line).items() if k != "digest"})
        if entry is None:
            continue
        entry.update(seq=len(out), prev=prev)
        prev = digest(entry)
        out.append(canonical_json({**entry, "digest": prev}).decode())
    ws.attempts.write_text("".join(f"{line}\n" for line in out))


def reseal_report(report_path, edit) -> dict:
    report = read_json(report_path)
    edit(report)
    report["digest"] = report_digest(report)
    write(report_path, report)
    return report


def rebuilt_promote(out, report) -> dict:
    """The decision the rule gives on the edited report, as a forger would write it."""
    d = read_json(out.decision_path)
    forged = build_decision(report=report, report_rel=d["report"]["path"], rendered=d["rendered"],
                            ladder=d["ladder"], task=d["task"], rollback=None, allow_first_approval=True)
    payload = forged.model_dump(mode="json")
    write(out.decision_path, payload)
    return payload


def pass_simulation(report):
    sim = next(g for g in report["gates"] if g["gate"] == "simulation")
    sim["status"], sim["reason"] = "pass", ""
    for t in sim["thresholds"]:
        t["verdict"], t["reason"] = "pass", ""
    return sim


# ---- forged decisions ----------------------------------------------------------------------
def test_flipped_decision_with_a_rechained_ledger_line(ws, keys):
    out = decide(ws, ladder_text(sim=0.1), key=keys["ci"])  # a signed reject
    d = read_json(out.decision_path)
    d["decision"] = "promote"
    d["digest"] = decision_digest(d)
    write(out.decision_path, d)
    append_entry(ws, d)
    res = check(out.decision_path)  # digests and chain are all consistent ...
    assert res.exit_code == 1
    assert "re-derived: the decision says promote, its report and gate file say reject (gate simulation " \
           "failed" in error_line(res)  # ... but the report says otherwise
    signed = check(out.decision_path, "--trusted-keys", keys["trusted"])
    assert signed.exit_code == 1
    assert "the decision is unsigned, and --trusted-keys requires a signature" in error_line(signed)


def test_edited_report_with_recomputed_digests_is_caught_by_rederivation(ws):
    out = decide(ws, ladder_text(sim=0.1))
    report = reseal_report(out.report_path, pass_simulation)  # verdicts flipped, the value left at 0.1
    forged = rebuilt_promote(out, report)
    append_entry(ws, forged)
    xml = ws.root / "junit.xml"
    res = check(out.decision_path, "--junit", str(xml))
    assert res.exit_code == 1
    assert ("re-derived: gate simulation: score >= 0.5 is recorded as pass on 0.1, but the recorded metrics "
            "give fail on 0.1") in error_line(res)
    integrity = next(ET.parse(xml).getroot().iter("testcase"))
    assert integrity.get("name") == "integrity" and integrity.find("failure") is not None  # not all green


def test_a_threshold_dropped_from_the_report_is_caught(ws):
    out = decide(ws, ladder_text(sim=0.1))

    def drop(report):
        pass_simulation(report)["thresholds"] = []

    append_entry(ws, rebuilt_promote(out, reseal_report(out.report_path, drop)))
    res = check(out.decision_path)
    assert res.exit_code == 1
    assert "re-derived: gate simulation: the thresholds recorded are not the gate file's" in error_line(res)


def test_a_consistent_forgery_needs_the_signature(ws, keys):
    """Metric, verdicts, status, digests, decision and ledger all rewritten consistently: only a
    signature tells (this is the documented limit of an unauthenticated check)."""
    out = decide(ws, ladder_text(sim=0.1), key=keys["ci"])
    original = read_json(out.decision_path)

    def better(report):
        sim = pass_simulation(report)
        sim["metrics"]["score"] = 0.9
        for t in sim["thresholds"]:
            t["value"] = 0.9

    forged = rebuilt_promote(out, reseal_report(out.report_path, better))
    append_entry(ws, forged)
    # The attempt log, unkeyed too, says the run was this promote.
    rechain_attempts(ws, lambda e: {**e, "decision": "promote", "decision_digest": forged["digest"],
                                    "report_digest": forged["report"]["digest"]})
    plain = check(out.decision_path)
    assert plain.exit_code == 0 and f"Warning: {UNAUTHENTICATED}" in plain.stderr
    res = check(out.decision_path, "--trusted-keys", keys["trusted"])
    assert res.exit_code == 1 and "the decision is unsigned" in error_line(res)
    # Replaying the genuine signature (of the reject, or onto this ledger line) does not help.
    rechain(ws, [])
    append_entry(ws, forged, signature=original["signature"])
    replay = check(out.decision_path, "--trusted-keys", keys["trusted"])
    assert replay.exit_code == 1
    assert f"the decision's signature by {keys['ci'].key_id} does not match its content" in error_line(replay)


# ---- the ledger --------------------------------------------------------------------------------
def _three_promotions(ws, key):
    return [decide(ws, ladder_text(), key=key, candidate=f"ckpt-00000000000000c{i}") for i in (1, 2, 3)]


def test_signed_promotions_verify_with_rotation(ws, keys):
    runs = _three_promotions(ws, keys["ci"])
    for out in runs:
        res = check(out.decision_path, "--trusted-keys", keys["trusted"])
        assert res.exit_code == 0, res.output
        assert f"signed by {keys['ci'].key_id}" in res.stdout and res.stderr == ""
    later = decide(ws, ladder_text(), key=keys["other"], candidate="ckpt-00000000000000c4")
    assert check(later.decision_path, "--trusted-keys", keys["rotated"]).exit_code == 0
    res = check(later.decision_path, "--trusted-keys", keys["trusted"])  # the new key not yet trusted
    assert res.exit_code == 1
    assert f"the decision is signed by {keys['other'].key_id}, which is not a trusted key" in error_line(res)


def test_rechained_ledger_is_refused_by_trusted_keys(ws, keys):
    runs = _three_promotions(ws, keys["ci"])
    rechain(ws, [0, 2])  # the middle promotion removed, the chain rebuilt around it
    assert [e.checkpoint_id for e in Ledger(ws.ledger).entries()] == ["ckpt-00000000000000c1",
                                                                     "ckpt-00000000000000c3"]
    res = check(runs[2].decision_path, "--trusted-keys", keys["trusted"])
    assert res.exit_code == 1
    assert f"the decision's signature by {keys['ci'].key_id} does not match its content" in error_line(res)
    assert "ledger entry 1 (ckpt-00000000000000c3): the entry's signature" in error_line(res)


def test_truncation_needs_the_expected_head(ws, keys):
    runs = _three_promotions(ws, keys["ci"])
    head = Ledger(ws.ledger).head()
    status = cli.invoke(app, ["ladder", "status"])
    assert f"head: {head}" in status.stdout
    assert (
        check(runs[0].decision_path, "--ledger-head", head, "--trusted-keys", keys["trusted"]).exit_code == 0
    )
    lines = ws.ledger.read_text().splitlines()
    ws.ledger.write_text("\n".join(lines[:2]) + "\n")  # the newest promotion removed
    # What is left is a signed chain: only the expected head tells.
    assert check(runs[0].decision_path, "--trusted-keys", keys["trusted"]).exit_code == 0
    res = check(runs[0].decision_path, "--trusted-keys", keys["trusted"], "--ledger-head", head)
    assert res.exit_code == 1
    assert error_line(res) == (
        f"Error: manifests/ledger.jsonl does not contain the expected head {head[:12]}…: "
        "it was truncated or rewritten"
    )
    bad = check(runs[0].decision_path, "--ledger-head", head[:12])
    assert bad.exit_code == 2 and "--ledger-head must be a full 64-hex-digit digest" in bad.stderr


def test_torn_ledger_line_is_set_aside_and_blocks_nothing(ws, monkeypatch):
    first = decide(ws, ladder_text())
    with open(ws.ledger, "ab") as f:
        f.write(b'{"seq":1,"prev":"0a1b')  # a crash mid-append
    res = check(first.decision_path)
    assert res.exit_code == 0
    assert "Warning: ledger manifests/ledger.jsonl: its last line is torn (21 bytes" in res.stderr
    reg = registry()
    second_inputs = make_inputs(ws, ladder_text(), reg, candidate_id="ckpt-00000000000000c2")
    monkeypatch.setattr(runner_mod, "load_inputs", lambda *a, **k: second_inputs)
    monkeypatch.setattr(runner_mod, "GATES", reg)
    run = cli.invoke(app, ["gate", "run", "--checkpoint", "c2", "--json"])
    assert run.exit_code == 0, run.output
    assert "set aside as ledger.jsonl.torn-" in run.stderr
    aside = list(ws.manifests.glob("ledger.jsonl.torn-*"))
    assert [p.read_bytes() for p in aside] == [b'{"seq":1,"prev":"0a1b']
    second = ws.root / json.loads(run.stdout)["decision_path"]
    for path in (first.decision_path, second):
        res = check(path)
        assert res.exit_code == 0 and "torn" not in res.stderr


# ---- the policy ---------------------------------------------------------------------------------
LAX = """
[ladder]
name = "test"
allow_first_approval = true

[[gate]]
name = "offline"
"""


def test_a_lax_gate_file_is_refused_by_policy(ws, tmp_path):
    policy = tmp_path / "ladder.toml"  # the repository's committed gate file
    policy.write_text(ladder_text())
    out = decide(ws, LAX)  # one gate, no thresholds: it promotes
    assert out.decision == "promote"
    res = check(out.decision_path, "--policy", str(policy))
    assert res.exit_code == 3
    made = read_json(out.decision_path)["inputs"]["gate_file"]["sha256"]
    assert error_line(res) == (
        f"Error: decision {out.run_id} was made under gate file gates/ladder.toml (sha256 "
        f"{made[:12]}), not under --policy {policy} (sha256 {digest_of(policy)[:12]})"
    )
    assert check(out.decision_path).exit_code == 0  # intact, as far as it goes
    same = decide(ws, ladder_text(), candidate="ckpt-00000000000000c2")
    assert check(same.decision_path, "--policy", str(policy)).exit_code == 0
    missing = check(out.decision_path, "--policy", "nope.toml")
    assert missing.exit_code == 2


def digest_of(path):
    from ilgate.hashing import file_sha256

    return file_sha256(path)


def test_require_baseline_refuses_a_first_approval(ws, tmp_path):
    first = decide(ws, ladder_text())
    xml = tmp_path / "junit.xml"
    res = check(first.decision_path, "--require-baseline", "--junit", str(xml))
    assert res.exit_code == 3
    assert error_line(res) == (
        f"Error: decision {first.run_id} is a first approval: value bounds only, no baseline, "
        "and --require-baseline refuses a promotion that was not compared with a baseline"
    )
    suite = ET.parse(xml).getroot()
    case = next(c for c in suite.iter("testcase") if c.get("name") == "decision")
    assert case.find("system-out").text == "promote — first approval: value bounds only, no baseline"
    assert "first approval" in case.find("failure").get("message")
    replay = next(c for c in suite.iter("testcase") if c.get("name") == "sequence_replay")
    assert ("not evaluated (first approval: value bounds only, no baseline): score - baseline >= -0.1"
            in replay.find("system-out").text)
    assert check(first.decision_path).exit_code == 0  # without the option a first approval promotes
    compared = decide(ws, ladder_text(), candidate="ckpt-00000000000000c2", baseline=True)
    res = check(compared.decision_path, "--require-baseline")
    assert res.exit_code == 0, res.output


# ---- decisions written before signing -------------------------------------------------------
def test_legacy_decision_and_ledger_stay_readable(ws, keys):
    out = decide(ws, ladder_text())
    # A report and workspace from before the attempt log: no attempt in either.
    report = reseal_report(out.report_path, lambda r: r.pop("attempt"))
    ws.attempts.unlink()
    d = read_json(out.decision_path)
    d["report"]["digest"] = report["digest"]
    legacy = {
        k: v for k, v in d.items()
        if k not in ("summary", "first_approval", "ledger", "signature", "digest", "attempt")
    }
    legacy.update(
        format="ilgate.decision/1", rubber_stamp=True, rubber_stamp_reasons=["no baseline checkpoint"]
    )
    legacy["digest"] = digest_without(legacy)
    write(out.decision_path, legacy)
    entry = json.loads(ws.ledger.read_text())
    old = {
        k: entry[k]
        for k in (
            "seq",
            "prev",
            "ladder",
            "task",
            "stage",
            "checkpoint_id",
            "release_id",
            "run_id",
            "decision_path",
            "baseline_id",
            "rollback_target",
        )
    }
    old.update(decision_digest=legacy["digest"], rubber_stamp=True)
    ws.ledger.write_text(canonical_json({**old, "digest": digest(old)}).decode() + "\n")
    res = check(out.decision_path)
    assert res.exit_code == 0, res.output
    assert "decision promote — first approval: value bounds only, no baseline" in res.stdout
    assert "Warning: attempts not recorded (decision predates the attempt log" in res.stderr
    assert check(out.decision_path, "--require-baseline").exit_code == 3
    refused = check(out.decision_path, "--require-attempts")
    assert refused.exit_code == 3 and "--require-attempts refuses a promotion" in error_line(refused)
    signed = check(out.decision_path, "--trusted-keys", keys["trusted"])
    assert signed.exit_code == 1 and "the decision is unsigned" in error_line(signed)
    status = cli.invoke(app, ["ladder", "status"])
    assert status.exit_code == 0 and "(0 signed, 1 unsigned)" in status.stdout


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda d: d["inputs"].pop("checkpoint"),
            "references its inputs in a form ilgate does not read (KeyError",
        ),
        (lambda d: d.pop("report"), "is not a decision ilgate reads (report: Field required)"),
        (
            lambda d: d.update(ledger={"sequence": "x"}),
            "is not a decision ilgate reads (ledger.sequence: Input should be",
        ),
    ],
)
def test_malformed_but_consistently_digested_decision_is_one_error(ws, edit, message):
    out = decide(ws, ladder_text())
    d = read_json(out.decision_path)
    edit(d)
    d["inputs_digest"] = digest(d["inputs"])
    d["digest"] = decision_digest(d)
    write(out.decision_path, d)
    res = check(out.decision_path)
    assert res.exit_code == 1 and len(res.stderr.splitlines()) == 1
    assert message in res.stderr, res.stderr
