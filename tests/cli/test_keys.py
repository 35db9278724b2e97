"""`ilgate keys generate`: the private key outside the workspace and the repository, the public
record printed and added to a trusted keys file (several keys: rotation)."""

from __future__ import annotations

import json
import stat

from ilgate.signing import load_signing_key, load_trusted_keys
from tests.cli.test_errors import assert_error


def test_generate_prints_the_public_record_and_builds_a_trusted_keys_file(cli, ws, tmp_path):
    trusted = ws.root / "trusted_keys.json"  # public keys: the repository commits this file
    res = cli("keys", "generate", "--out", tmp_path / "keys" / "a.pem", "--trusted-keys", trusted, "--json")
    assert res.exit_code == 0, res.output
    first = json.loads(res.stdout)
    assert first["key_id"].startswith("key-") and first["algorithm"] == "ed25519"
    assert stat.S_IMODE((tmp_path / "keys" / "a.pem").stat().st_mode) == 0o600
    assert load_signing_key(tmp_path / "keys" / "a.pem").key_id == first["key_id"]
    text = cli("keys", "generate", "--out", tmp_path / "keys" / "b.pem", "--trusted-keys", trusted)
    assert text.exit_code == 0, text.output
    assert text.stdout.splitlines()[0].startswith("key-") and f"added to {trusted}" in text.stdout
    assert len(load_trusted_keys(trusted)) == 2  # the old key keeps verifying during a rotation
    assert "BEGIN" not in trusted.read_text()


def test_the_private_key_stays_out_of_the_workspace(cli, ws, tmp_path):
    assert_error(cli("keys", "generate", "--out", ws.root / "keys" / "k.pem"), 2,
                 f"the private key must live outside the workspace, got {ws.root / 'keys' / 'k.pem'}")
    assert not (ws.root / "keys" / "k.pem").exists()


def test_the_private_key_stays_out_of_the_repository(cli, tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    (repo / ".git").mkdir(parents=True)
    monkeypatch.chdir(repo)
    assert_error(
        cli("keys", "generate", "--out", repo / "secrets" / "k.pem"),
        2,
        f"the private key must live outside the repository ({repo}), got {repo / 'secrets' / 'k.pem'}",
    )


def test_an_existing_key_is_never_overwritten(cli, ws, tmp_path):
    assert cli("keys", "generate", "--out", tmp_path / "k.pem").exit_code == 0
    before = (tmp_path / "k.pem").read_bytes()
    assert_error(cli("keys", "generate", "--out", tmp_path / "k.pem"), 2,
                 f"{tmp_path / 'k.pem'} exists; refusing to overwrite a key")
    assert (tmp_path / "k.pem").read_bytes() == before


def test_default_location_is_the_users_config(cli, ws, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    res = cli("keys", "generate", "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["private_key"] == str(tmp_path / "config" / "ilgate" / "signing-key.pem")


def test_a_generate_that_fails_writes_no_key(cli, ws, tmp_path):
    # Issue 19 #6: `keys generate` whose trusted keys file cannot be read or written left the new
    # private key behind. Now it is all or nothing.
    bad = tmp_path / "not-json.json"
    bad.write_text("{")
    assert_error(cli("keys", "generate", "--out", tmp_path / "k1.pem", "--trusted-keys", bad), 1,
                 f"trusted keys file {bad} is not JSON")
    assert not (tmp_path / "k1.pem").exists() and bad.read_text() == "{"
    unwritable = tmp_path / "missing-dir" / "sub" / "trusted.json"
    (tmp_path / "missing-dir").write_text("a file where a folder should be")
    res = cli("keys", "generate", "--out", tmp_path / "k2.pem", "--trusted-keys", unwritable)
    assert res.exit_code == 1 and res.stderr.startswith(f"Error: cannot write trusted keys file {unwritable}")
    assert res.stderr.strip().endswith("the new private key was not kept")
    assert not (tmp_path / "k2.pem").exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temp left
