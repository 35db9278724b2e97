"""Ed25519 signing of decisions: a forged, replayed or unknown-key statement is refused."""

from __future__ import annotations

import json
import stat

import pytest

from ilgate.errors import ConfigError, IntegrityError, UsageError
from ilgate.signing import (
    generate_key,
    load_signing_key,
    load_trusted_keys,
    statement,
    verify,
    write_trusted_keys,
)


def _stmt(**over):
    base = dict(checkpoint_id="ckpt-1", release_id="rel-1", processor_id="proc-1", gate_file_digest="g" * 64,
                report_digest="r" * 64, decision="promote", ledger_sequence=3, ledger_previous="h" * 64)
    return statement(**{**base, **over})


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


@pytest.mark.parametrize("field,value", [("decision", "reject"), ("checkpoint_id", "ckpt-2"),
                                         ("ledger_sequence", 4), ("report_digest", "x" * 64),
                                         ("gate_file_digest", "y" * 64), ("ledger_previous", "z" * 64)])
def test_any_changed_field_breaks_the_signature(keys, field, value):
    sig = keys["key"].sign(_stmt())
    with pytest.raises(IntegrityError, match="does not match its content"):
        verify(_stmt(**{field: value}), sig, keys["trusted"])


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
