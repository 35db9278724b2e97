"""Issue 19's attacks, built the way they were found: real signed decisions and real ledger edits,
every unkeyed digest recomputed and the chain rebuilt, as anyone who can write the workspace can.

Each attack passed `gate check --trusted-keys` (or `ladder status --trusted-keys`) before; each
must now exit non-zero with one `Error:` line, and the check must write nothing and move nothing.
"""

from __future__ import annotations

import json
from xml.etree import ElementTree as ET

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.decision import LEGACY_FORMAT, SIGNED_V1_FORMAT, decision_digest, read_decision
from ilgate.errors import IntegrityError
from ilgate.gates import runner as runner_mod
from ilgate.hashing import canonical_json, digest_without
from ilgate.ledger import GENESIS, Ledger, LedgerEntry
from ilgate.signing import legacy_statement
from tests.gates.fakes import ladder_text, make_inputs, read_json, registry

cli = CliRunner()


def decide(ws, text, key, candidate, baseline=False, stage="bc", **kw):
    reg = registry()
    inputs = make_inputs(ws, text, reg, candidate_id=candidate, baseline=baseline, stage=stage)
    return runner_mod.run_gates(inputs, registry=reg, signing_key=key, **kw)


def check(path, *args):
    return cli.invoke(app, ["gate", "check", str(path), *args])


def one_error(res) -> str:
    errors = [line for line in res.stderr.splitlines() if line.startswith("Error: ")]
    assert len(errors) == 1 and "Traceback" not in res.output, res.output
    return errors[0]


def snapshot(ws) -> dict[str, bytes]:
    """Every file of the workspace, to show a check wrote, moved and renumbered nothing."""
    return {p.relative_to(ws.root).as_posix(): p.read_bytes()
            for p in sorted(ws.root.rglob("*")) if p.is_file()}


def rewrite_ledger(ws, edit) -> None:
    """Apply ``edit(seq, entry)`` to every ledger line, then fix every prev and digest (re-chained)."""
    out, prev = [], GENESIS
    for line in ws.ledger.read_text().splitlines():
        entry = {k: v for k, v in json.loads(line).items() if k != "digest"}
        edit(entry["seq"], entry)
        entry["prev"] = prev
        prev = digest_without(entry)
        out.append(canonical_json({**entry, "digest": prev}).decode())
    ws.ledger.write_text("\n".join(out) + "\n")


def redigest(path, edit) -> dict:
    d = read_json(path)
    edit(d)
    d["digest"] = decision_digest(d)
    path.write_text(json.dumps(d))
    return d


@pytest.fixture
def history(ws, keys, tmp_path):
    """Three signed promotions of one ladder: c1 and c2 compared with a baseline, c3 the newest,
    a first approval; the policy is the committed gate file; the head CI recorded before c3."""
    policy = tmp_path / "ladder.toml"
    policy.write_text(ladder_text())
    c1 = decide(ws, ladder_text(), keys["ci"], "ckpt-00000000000000c1", baseline=True, stage="bc")
    c2 = decide(ws, ladder_text(), keys["ci"], "ckpt-00000000000000c2", baseline=True, stage="chunked")
    head_before = Ledger(ws.ledger).head()
    c3 = decide(ws, ladder_text(), keys["ci"], "ckpt-00000000000000c3", stage="act")
    assert [c1.decision, c2.decision, c3.decision] == ["promote"] * 3
    assert read_json(c3.decision_path)["first_approval"] is True
    return {"runs": [c1, c2, c3], "policy": str(policy), "head_before": head_before}


def strict(history, keys, *extra):
    return ["--trusted-keys", keys["trusted"], "--policy", history["policy"], "--require-baseline",
            "--ledger-head", history["head_before"], *extra]


# ---- 1: a format downgrade of a signed first approval ------------------------------------
@pytest.mark.parametrize("fmt", [LEGACY_FORMAT, SIGNED_V1_FORMAT, None])
def test_a_downgraded_first_approval_no_longer_passes_require_baseline(ws, keys, history, tmp_path, fmt):
    newest = history["runs"][2]
    genuine = check(newest.decision_path, *strict(history, keys))
    assert genuine.exit_code == 3 and "first approval" in one_error(genuine)  # what it should say

    def downgrade(d):
        if fmt is not None:
            d["format"] = fmt
        d["first_approval"] = False
        d["baseline_id"] = "ckpt-00000000000000c2"
        d["summary"] = "promote — every gate passed against ckpt-00000000000000c2"
    forged = redigest(newest.decision_path, downgrade)

    def relabel(seq, entry):
        if seq == 2:
            entry.update(decision_digest=forged["digest"], first_approval=False,
                         baseline_id="ckpt-00000000000000c2")
            if fmt is not None:
                entry.pop("decision_format", None)
                entry.pop("rollback", None)
                entry.pop("run_options", None)
    rewrite_ledger(ws, relabel)
    before = snapshot(ws)
    xml = tmp_path / "junit.xml"
    res = check(newest.decision_path, *strict(history, keys, "--junit", str(xml), "--json"))
    assert res.exit_code == 1
    assert json.loads(res.stdout)["intact"] is False
    err = one_error(res)
    if fmt is not None:
        assert f"decision format {fmt} is signed over fewer fields than CI acts on" in err
    assert f"the decision's signature by {keys['ci'].key_id} does not match its content" in err
    assert int(ET.parse(xml).getroot().get("failures")) >= 1
    # Even unauthenticated, the re-derivation refuses the relabelled fields (no legacy early return).
    plain = check(newest.decision_path)
    assert plain.exit_code == 1
    assert "the decision's baseline_id, first_approval" in one_error(plain)
    # And the ledger with the relabelled entry is not "signed and verified".
    status = cli.invoke(app, ["ladder", "status", "--trusted-keys", keys["trusted"]])
    assert status.exit_code == 1 and "ledger entry 2 (ckpt-00000000000000c3)" in one_error(status)
    assert snapshot(ws) == before


# ---- 2: --policy binds the run options -------------------------------------------------------
def test_policy_refuses_a_promotion_made_with_fewer_episodes(ws, keys, tmp_path):
    policy = tmp_path / "ladder.toml"
    # The committed file: simulation runs 3 episodes; it allows the checkpoint a second attempt.
    text = ladder_text().replace('name = "test"', 'name = "test"\nattempts = 2')
    policy.write_text(text)
    out = decide(ws, text, keys["ci"], "ckpt-00000000000000c1", episodes=1)
    assert out.decision == "promote"
    assert read_json(out.report_path)["gates"][2]["metrics"]["episodes"] == 1
    before = snapshot(ws)
    res = check(out.decision_path, "--trusted-keys", keys["trusted"], "--policy", str(policy))
    assert res.exit_code == 3
    assert one_error(res) == (
        f"Error: decision {out.run_id} was run with --episodes 1, and the gate file {policy} prescribes "
        "its own episode counts ([ladder] allow_overrides does not name episodes)")
    assert snapshot(ws) == before
    # Run as the gate file prescribes, the same checkpoint passes the same check.
    same = decide(ws, text, keys["ci"], "ckpt-00000000000000c1")
    again = check(same.decision_path, "--trusted-keys", keys["trusted"], "--policy", str(policy))
    assert again.exit_code == 0, again.output


def test_a_gate_file_may_let_episodes_vary(ws, keys, tmp_path):
    text = ladder_text().replace('allow_first_approval = true',
                                 'allow_first_approval = true\nallow_overrides = ["episodes"]')
    policy = tmp_path / "ladder.toml"
    policy.write_text(text)
    out = decide(ws, text, keys["ci"], "ckpt-00000000000000c1", episodes=1)
    res = check(out.decision_path, "--trusted-keys", keys["trusted"], "--policy", str(policy))
    assert res.exit_code == 0, res.output
    # The episode count is signed: rewriting it in the ledger entry breaks the signature.
    rewrite_ledger(ws, lambda seq, e: e["run_options"].update(episodes=3))
    forged = check(out.decision_path, "--trusted-keys", keys["trusted"], "--policy", str(policy))
    assert forged.exit_code == 1 and "names another run options than the decision" in one_error(forged)


def test_only_is_refused_by_policy(ws, keys, tmp_path):
    policy = tmp_path / "ladder.toml"
    policy.write_text(ladder_text())
    out = decide(ws, ladder_text(), keys["ci"], "ckpt-00000000000000c1", only=["offline"])
    res = check(out.decision_path, "--trusted-keys", keys["trusted"], "--policy", str(policy))
    assert res.exit_code == 3
    assert f"decision {out.run_id} was run with --only, leaving out sequence_replay, simulation" in res.stderr


# ---- 3: the rollback target is signed and re-derived from the ledger ---------------------------
@pytest.mark.parametrize("redirect", ["null", "first entry"])
def test_a_redirected_rollback_target_is_caught(ws, keys, history, redirect):
    newest = history["runs"][2]
    assert read_json(newest.decision_path)["rollback_target"]["checkpoint_id"] == "ckpt-00000000000000c2"
    first = Ledger(ws.ledger).entries()[0].as_rollback().model_dump(mode="json")
    target = None if redirect == "null" else first
    forged = redigest(newest.decision_path, lambda d: d.update(rollback_target=target))

    def edit(seq, entry):
        if seq == 2:
            entry.update(decision_digest=forged["digest"], rollback=target,
                         rollback_target=target["checkpoint_id"] if target else None)
    rewrite_ledger(ws, edit)
    before = snapshot(ws)
    res = check(newest.decision_path, "--trusted-keys", keys["trusted"], "--policy", history["policy"],
                "--ledger-head", history["head_before"])
    assert res.exit_code == 1
    err = one_error(res)
    assert "is not the ledger's last approved checkpoint of test/lift before entry 2: " \
           "ckpt-00000000000000c2 (entry 1)" in err
    assert "does not match its content" in err
    plain = check(newest.decision_path)  # re-derived even without keys
    assert plain.exit_code == 1 and "ckpt-00000000000000c2 (entry 1)" in one_error(plain)
    assert snapshot(ws) == before


def test_a_stale_rollback_target_is_refused_at_append(ws, keys):
    """The append re-checks the rollback under the ledger's lock: a promotion recorded while the
    run ran would make the new entry's rollback target a lie."""
    decide(ws, ladder_text(), keys["ci"], "ckpt-00000000000000c1")
    stale = decide(ws, ladder_text(), keys["ci"], "ckpt-00000000000000c2", record=False)
    decide(ws, ladder_text(), keys["ci"], "ckpt-00000000000000c3")  # recorded meanwhile
    before = ws.ledger.read_bytes()
    with pytest.raises(IntegrityError, match="names rollback target ckpt-00000000000000c1, but the "
                       "ledger's last approved checkpoint of test/lift is now ckpt-00000000000000c3"):
        Ledger(ws.ledger).append_promotion(read_decision(read_json(stale.decision_path)), "x", keys["ci"])
    assert ws.ledger.read_bytes() == before


# ---- 4: ladder status shows as verified only what a signature covers -----------------------------
def test_a_relabelled_stage_is_not_shown_as_verified(ws, keys, history):
    rewrite_ledger(ws, lambda seq, e: e.update(stage="chunked") if seq == 2 else None)
    before = snapshot(ws)
    res = cli.invoke(app, ["ladder", "status", "--trusted-keys", keys["trusted"]])
    assert res.exit_code == 1
    assert f"ledger entry 2 (ckpt-00000000000000c3): the entry's signature by {keys['ci'].key_id} does not " \
           "match its content" in one_error(res)
    assert snapshot(ws) == before


def test_ladder_status_names_what_an_older_signature_does_not_cover(ws, keys, history):
    genuine = cli.invoke(app, ["ladder", "status", "--trusted-keys", keys["trusted"]])
    assert genuine.exit_code == 0, genuine.output
    assert "3 signed and verified" in genuine.stdout and "unauthenticated" not in genuine.stdout
    assert f"signed by {keys['ci'].key_id}, verified" in genuine.stdout
    unverified = cli.invoke(app, ["ladder", "status"])
    assert f"signed by {keys['ci'].key_id}, not verified" in unverified.stdout
    assert "signatures not verified: pass --trusted-keys" in unverified.stdout
    # An entry signed over statement/1 (before this format): re-signed as such by the key holder.
    key = keys["ci"]

    def to_v1(seq, e):
        if seq == 0:
            for k in ("decision_format", "rollback", "run_options"):
                e.pop(k)
            stmt = legacy_statement(checkpoint_id=e["checkpoint_id"], release_id=e["release_id"],
                                    processor_id=e["processor_id"], gate_file_digest=e["gate_file_digest"],
                                    report_digest=e["report_digest"], decision="promote",
                                    ledger_sequence=0, ledger_previous=GENESIS)
            e["signature"] = key.sign(stmt)
    rewrite_ledger(ws, to_v1)
    # (the later entries' signatures cover their prev, which changed: re-sign them as the key holder would)
    entries = Ledger(ws.ledger).entries()
    lines = ws.ledger.read_text().splitlines()
    out, prev = [lines[0]], entries[0].digest
    for e in entries[1:]:
        body = {k: v for k, v in json.loads(lines[e.seq]).items() if k != "digest"}
        body["prev"] = prev
        stmt = LedgerEntry.model_validate({**body, "digest": ""}).statement()
        body["signature"] = key.sign(stmt)
        prev = digest_without(body)
        out.append(canonical_json({**body, "digest": prev}).decode())
    ws.ledger.write_text("\n".join(out) + "\n")
    res = cli.invoke(app, ["ladder", "status", "--trusted-keys", keys["trusted"]])
    assert res.exit_code == 0, res.output
    assert "some entries were signed before ilgate.statement/2: their baseline_id, decision_digest, " \
           "decision_format, first_approval, ladder, rollback_target, run_id, run_options, stage, task are " \
           "not covered by the signature" in res.stdout
    rungs = {line.split()[0]: line for line in res.stdout.splitlines() if line.startswith("  ")
             and not line.startswith("  rollback")}
    assert "ckpt-00000000000000c1" in rungs["bc"] and "unauthenticated: decision_format" in rungs["bc"]
    assert rungs["act"].endswith(f"signed by {key.key_id}, verified)")
