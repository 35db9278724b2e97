"""`ilgate gate run` through the CLI with the loaders replaced by fakes: exit codes, --json and
the one-line error of a reject."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.gates import runner as runner_mod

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
    assert res.stderr == "Error: decision reject: gate offline failed (owner: dataset/processors)\n"
    res = cli.invoke(app, ["gate", "run", "--checkpoint", "c", "--only", " , "])
    assert res.exit_code == 2 and "--only needs at least one gate name" in res.stderr
