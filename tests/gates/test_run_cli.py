"""`ilgate gate run` through the CLI with the loaders replaced by fakes: exit codes, --json and
the one-line error of a reject."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.gates import runner as runner_mod
from ilgate.signing import generate_key, write_trusted_keys

from .fakes import ladder_text, make_inputs, make_workspace, registry

cli = CliRunner()


@pytest.fixture
def ws(tmp_path, monkeypatch):
    ws = make_workspace(tmp_path / "ws")
    monkeypatch.chdir(ws.root)
    return ws


def check(path, *args):
    return cli.invoke(app, ["gate", "check", str(path), *args])


# ---- `ilgate gate run` through the CLI, with the loaders replaced by fakes ------------------
@pytest.fixture
def fake_loading(ws, monkeypatch):
    reg = registry()
    state = {}

    def prepare(text, baseline=False):
        state["inputs"] = make_inputs(ws, text, reg, baseline=baseline)

    monkeypatch.setattr(runner_mod, "load_inputs", lambda ws_, ckpt, base, gates: state["inputs"])
    monkeypatch.setattr(runner_mod, "GATES", reg)
    return prepare


def test_gate_run_cli_promote_and_json(ws, fake_loading):
    fake_loading(ladder_text())
    res = cli.invoke(app, ["gate", "run", "--checkpoint", "ckpt-00000000000000c1", "--json"])
    assert res.exit_code == 0, res.output
    payload = json.loads(res.stdout)
    assert payload["decision"] == "promote" and payload["run_id"].startswith("run-")
    assert payload["decision_path"] == f"reports/{payload['run_id']}/decision.json"
    assert check(ws.root / payload["decision_path"]).exit_code == 0


def test_gate_run_cli_reject_exits_3(ws, fake_loading):
    fake_loading(ladder_text(offline=0.0))
    res = cli.invoke(app, ["gate", "run", "--checkpoint", "ckpt-00000000000000c1"])
    assert res.exit_code == 3
    assert "offline" in res.stdout and "skipped" in res.stdout
    warning, error = res.stderr.splitlines()
    assert warning.startswith("Warning: no signing key (--signing-key or $ILGATE_SIGNING_KEY): decision run-")
    assert error == "Error: decision reject: gate offline failed (owner: dataset/processors)"
    res = cli.invoke(app, ["gate", "run", "--checkpoint", "c", "--only", " , "])
    assert res.exit_code == 2 and "--only needs at least one gate name" in res.stderr


# ---- signing ------------------------------------------------------------------------------
@pytest.fixture
def key(tmp_path):
    pub = generate_key(tmp_path / "keys" / "ci.pem")
    write_trusted_keys(tmp_path / "trusted.json", [pub])
    return {"path": tmp_path / "keys" / "ci.pem", "trusted": tmp_path / "trusted.json", "id": pub["key_id"]}


def test_gate_run_signs_with_a_key_and_says_so(ws, fake_loading, key):
    fake_loading(ladder_text())
    res = cli.invoke(
        app, ["gate", "run", "--checkpoint", "ckpt-00000000000000c1", "--signing-key", str(key["path"])]
    )
    assert res.exit_code == 0, res.output
    assert res.stderr == ""  # signed: nothing to warn about
    first, *_, last = res.stdout.splitlines()
    assert first.endswith(": promote (first approval: value bounds only, no baseline)")
    assert last.endswith(f"decision.json (signed by {key['id']})")
    decision = json.loads(Path(last.split()[1]).read_text())
    assert decision["signature"]["key_id"] == key["id"] and decision["ledger"]["sequence"] == 0
    ok = check(last.split()[1], "--trusted-keys", str(key["trusted"]))
    assert ok.exit_code == 0 and f"signed by {key['id']}" in ok.stdout and ok.stderr == ""


def test_gate_run_takes_the_key_from_the_environment(ws, fake_loading, key, monkeypatch):
    fake_loading(ladder_text(offline=0.0))  # a reject is signed too
    monkeypatch.setenv("ILGATE_SIGNING_KEY", str(key["path"]))
    res = cli.invoke(app, ["gate", "run", "--checkpoint", "ckpt-00000000000000c1", "--json"])
    assert res.exit_code == 3
    payload = json.loads(res.stdout)
    assert payload["signed_by"] == key["id"] and payload["first_approval"] is False
    ok = check(ws.root / payload["decision_path"], "--trusted-keys", str(key["trusted"]))
    assert ok.exit_code == 3 and ok.stderr.startswith("Error: decision run-") and "is reject" in ok.stderr


def test_gate_run_with_a_bad_key_fails_before_running(ws, fake_loading, tmp_path):
    fake_loading(ladder_text())
    (tmp_path / "bad.pem").write_text("not a key")
    res = cli.invoke(app, ["gate", "run", "--checkpoint", "ckpt-00000000000000c1", "--signing-key",
                           str(tmp_path / "bad.pem")])
    assert (res.exit_code, res.stderr) == (
        1,
        f"Error: signing key {tmp_path / 'bad.pem'} is not a PEM Ed25519 private key (ValueError)\n",
    )
    assert not list(ws.reports.glob("run-*"))
