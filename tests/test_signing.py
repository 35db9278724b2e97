"""Ed25519 signing of decisions: a forged, replayed or unknown-key statement is refused."""

from __future__ import annotations

import json
import stat

import pytest

from ilgate.errors import ConfigError, IntegrityError, UsageError
from ilgate.signing import (
    LEGACY_STATEMENT_FIELDS,
    LEGACY_UNSIGNED,
    STATEMENT_FIELDS,
    generate_key,
    legacy_statement,
    load_signing_key,
    load_trusted_keys,
    statement,
    unauthenticated,
    verify,
    write_trusted_keys,
)

BASE = dict(decision_format="ilgate.decision/3", decision_digest="d" * 64, decision="promote",
            first_approval=False, baseline_id="ckpt-0",
            rollback_target={"checkpoint_id": "ckpt-0", "stage": "bc", "run_id": "run-0", "ledger_seq": 2,
                             "ledger_digest": "p" * 64},
            ladder="default", task="lift", stage="chunked", run_id="run-1", checkpoint_id="ckpt-1",
            release_id="rel-1", processor_id="proc-1", gate_file_digest="g" * 64, report_digest="r" * 64,
            run_options={"only": None, "episodes": None, "keep_going": False}, ledger_sequence=3,
            ledger_previous="h" * 64)
# Another value for every field: each must break the signature.
CHANGED = dict(decision_format="ilgate.decision/2", decision_digest="e" * 64, decision="reject",
               first_approval=True, baseline_id=None, rollback_target=None, ladder="other", task="square",
               stage="act", run_id="run-2", checkpoint_id="ckpt-2", release_id="rel-2", processor_id="proc-2",
               gate_file_digest="y" * 64, report_digest="x" * 64,
               run_options={"only": None, "episodes": 1, "keep_going": False}, ledger_sequence=4,
               ledger_previous="z" * 64)


def _stmt(**over):
    return statement(**{**BASE, **over})


def _legacy(**over):
    return legacy_statement(**{k: v for k, v in {**BASE, **over}.items() if k in LEGACY_STATEMENT_FIELDS})


@pytest.fixture()
def keys(tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    pub = generate_key(tmp_path / "keys" / "ci.pem", workspace_root=ws)
    other = generate_key(tmp_path / "keys" / "other.pem")
    write_trusted_keys(tmp_path / "trusted.json", [pub])
    return {"pub": pub, "key": load_signing_key(tmp_path / "keys" / "ci.pem"),
            "other": load_signing_key(tmp_path / "keys" / "other.pem"), "other_pub": other,
            "trusted": load_trusted_keys(tmp_path / "trusted.json"), "tmp": tmp_path}


def test_sign_and_verify(keys):
    sig = keys["key"].sign(_stmt())
    assert verify(_stmt(), sig, keys["trusted"]) == keys["pub"]["key_id"]
    assert stat.S_IMODE((keys["tmp"] / "keys" / "ci.pem").stat().st_mode) == 0o600


def test_every_field_is_covered_and_changed_in_the_test():
    assert set(CHANGED) == set(STATEMENT_FIELDS) == set(BASE)
    assert all(CHANGED[f] != BASE[f] for f in STATEMENT_FIELDS)


@pytest.mark.parametrize("field", STATEMENT_FIELDS)
def test_any_changed_field_breaks_the_signature(keys, field):
    sig = keys["key"].sign(_stmt())
    with pytest.raises(IntegrityError, match="does not match its content"):
        verify(_stmt(**{field: CHANGED[field]}), sig, keys["trusted"])


def test_a_signature_of_one_statement_format_never_verifies_as_the_other(keys):
    """Issue 19 #1: the format is inside the signed message, so no downgrade can reuse a signature."""
    assert verify(_legacy(), keys["key"].sign(_legacy()), keys["trusted"]) == keys["pub"]["key_id"]
    with pytest.raises(IntegrityError, match="does not match"):
        verify(_legacy(), keys["key"].sign(_stmt()), keys["trusted"])
    with pytest.raises(IntegrityError, match="does not match"):
        verify(_stmt(), keys["key"].sign(_legacy()), keys["trusted"])
    # What a statement/1 leaves out is named, so no reader shows it as verified.
    assert unauthenticated(_stmt()) == ()
    assert set(unauthenticated(_legacy())) == set(STATEMENT_FIELDS) - set(LEGACY_STATEMENT_FIELDS)
    assert set(LEGACY_UNSIGNED) == set(STATEMENT_FIELDS) - set(LEGACY_STATEMENT_FIELDS)


def test_unknown_key_and_unsigned(keys):
    with pytest.raises(IntegrityError, match="not a trusted key"):
        verify(_stmt(), keys["other"].sign(_stmt()), keys["trusted"])
    with pytest.raises(IntegrityError, match="unsigned"):
        verify(_stmt(), None, keys["trusted"])
    bad = {**keys["key"].sign(_stmt()), "signature": "!!notbase64"}
    with pytest.raises(IntegrityError, match="does not match"):
        verify(_stmt(), bad, keys["trusted"])


def test_rotation_two_trusted_keys(keys):
    write_trusted_keys(keys["tmp"] / "both.json", [keys["pub"], keys["other_pub"]])
    trusted = load_trusted_keys(keys["tmp"] / "both.json")
    assert verify(_stmt(), keys["other"].sign(_stmt()), trusted) == keys["other_pub"]["key_id"]


def test_key_inside_workspace_and_overwrite_refused(tmp_path):
    with pytest.raises(UsageError, match="outside the workspace"):
        generate_key(tmp_path / "k.pem", workspace_root=tmp_path)
    generate_key(tmp_path / "a" / "k.pem")
    with pytest.raises(UsageError, match="refusing to overwrite"):
        generate_key(tmp_path / "a" / "k.pem")


@pytest.mark.parametrize("content,message", [("[]", "must hold"), ("{", "not JSON"),
                                             ('{"keys": [{"public_key": "AAAA"}]}', "not an Ed25519"),
                                             ('{"keys": [1]}', "no public_key")])
def test_bad_trusted_keys_files(tmp_path, content, message):
    (tmp_path / "t.json").write_text(content)
    with pytest.raises(ConfigError, match=message):
        load_trusted_keys(tmp_path / "t.json")


def test_bad_private_key(tmp_path, monkeypatch):
    (tmp_path / "k.pem").write_text("garbage")
    with pytest.raises(ConfigError, match="not a PEM Ed25519 private key"):
        load_signing_key(tmp_path / "k.pem")
    monkeypatch.delenv("ILGATE_SIGNING_KEY", raising=False)
    assert load_signing_key() is None
    monkeypatch.setenv("ILGATE_SIGNING_KEY", str(tmp_path / "missing.pem"))
    with pytest.raises(ConfigError, match="does not exist"):
        load_signing_key()


def test_statement_is_exactly_the_fields():
    with pytest.raises(ValueError, match="missing"):
        statement(checkpoint_id="c")
    assert json.dumps(_stmt(), sort_keys=True)
