"""`ilgate gate check` (ilgate.report.verify): 0 for an intact promote, 3 for an intact reject, 1 for
anything altered; JUnit XML with one testcase per gate."""

from __future__ import annotations

import json
import re
from xml.etree import ElementTree as ET

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.gates import runner as runner_mod
from ilgate.report.verify import UNAUTHENTICATED
from tests.gates.fakes import ladder_text, make_inputs, make_workspace, read_json, registry

cli = CliRunner()


@pytest.fixture
def ws(tmp_path, monkeypatch):
    ws = make_workspace(tmp_path / "ws")
    monkeypatch.chdir(ws.root)
    return ws


def decide(ws, text, **kw):
    reg = registry()
    return runner_mod.run_gates(make_inputs(ws, text, reg), registry=reg, **kw)


def check(path, *args):
    return cli.invoke(app, ["gate", "check", str(path), *args])


def test_intact_promote_exits_0(ws):
    out = decide(ws, ladder_text())
    res = check(out.decision_path)
    assert res.exit_code == 0, res.output
    assert res.stdout.endswith(
        "intact (12 files verified, unauthenticated), decision promote — first approval: "
        "value bounds only, no baseline\n"
    )
    assert res.stderr == f"Warning: {UNAUTHENTICATED}\n"  # without --trusted-keys
    js = json.loads(check(out.decision_path, "--json").stdout)
    assert js["intact"] and js["decision"] == "promote" and js["files_checked"] >= 8
    assert js["first_approval"] and js["signed_by"] is None and js["ledger_seq"] == 0
    assert js["checkpoint_id"] == "ckpt-00000000000000c1"  # what CI compares with what it deploys


def test_intact_reject_exits_3(ws):
    out = decide(ws, ladder_text(sim=0.1))
    res = check(out.decision_path)
    assert res.exit_code == 3, res.output
    warning, error = res.stderr.splitlines()
    assert warning == f"Warning: {UNAUTHENTICATED}"
    assert error.startswith("Error: decision run-") and "gate simulation failed" in error


@pytest.mark.parametrize(
    "tamper, message",
    [
        (lambda ws, d: _edit_json(d / "decision.json", "rubber_stamp", False), "decision .* was altered"),
        (lambda ws, d: _edit_json(d / "report.json", "run_id", "run-x"), "report .* was altered"),
        (lambda ws, d: (d / "report.html").write_text("<html>fine</html>"), "report.html .* was altered"),
        (
            lambda ws, d: (d / "ladder.toml").write_text("# looser\n"),
            "gate file \\(as used\\) .* was altered",
        ),
        (
            lambda ws, d: (d / "artifacts/offline/scores.json").write_text("{}"),
            "offline artifact .* was altered",
        ),
        (
            lambda ws, d: (ws.checkpoint_dir("ckpt-00000000000000c1") / "model.safetensors").write_bytes(
                b"x"
            ),
            "checkpoint file .*model.safetensors was altered",
        ),
        (
            lambda ws, d: (ws.checkpoint_dir("ckpt-00000000000000c1") / "extra.bin").write_bytes(b"x"),
            "checkpoint folder has files the report never saw",
        ),
        (
            lambda ws, d: ws.manifest_path("checkpoints", "ckpt-00000000000000c1").unlink(),
            "checkpoint manifest .* is missing",
        ),
        (
            lambda ws, d: ws.manifest_path("processors", "proc-00000000000000bb").write_text("{}"),
            "processor manifest .* was altered",
        ),
        (
            lambda ws, d: (
                ws.release_dir("rel-00000000000000aa") / "data/chunk-000/file-000.parquet"
            ).write_bytes(b"y"),
            "release file data/chunk-000/file-000.parquet was altered",
        ),
        (lambda ws, d: ws.ledger.write_text(""), "not recorded in manifests/ledger.jsonl"),
    ],
)
def test_anything_altered_exits_1(ws, tamper, message):
    out = decide(ws, ladder_text())
    assert check(out.decision_path).exit_code == 0
    tamper(ws, out.report_dir)
    res = check(out.decision_path)
    assert res.exit_code == 1, res.output
    assert res.stderr.startswith("Error: ")
    assert re.search(message, res.stderr), res.stderr


def test_tampered_reject_exits_1_not_3(ws):
    out = decide(ws, ladder_text(sim=0.1))
    _edit_json(out.report_dir / "decision.json", "decision", "promote")  # a reject dressed up
    res = check(out.decision_path)
    assert res.exit_code == 1 and "was altered" in res.stderr


def _edit_json(path, key, value):
    data = read_json(path)
    data[key] = value
    path.write_text(json.dumps(data))


def test_junit_has_one_testcase_per_gate(ws, tmp_path):
    out = decide(ws, ladder_text(replay=0.1))  # stops at sequence_replay
    xml_path = tmp_path / "gates.xml"
    res = check(out.decision_path, "--junit", str(xml_path))
    assert res.exit_code == 3
    suite = ET.parse(xml_path).getroot()
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    assert list(cases) == ["integrity", "decision", "offline", "sequence_replay", "simulation"]
    assert suite.get("tests") == "5" and suite.get("failures") == "2" and suite.get("skipped") == "1"
    assert cases["integrity"].find("failure") is None
    assert cases["decision"].find("failure").get("message").startswith("decision run-")  # a reject: refused
    assert cases["offline"].find("failure") is None and cases["offline"].find("skipped") is None
    failure = cases["sequence_replay"].find("failure")
    assert failure.get("message") == "score >= 0.5: got 0.1"
    assert "owner: horizon/aggregation config" in failure.get("type")
    assert "failed first" in cases["simulation"].find("skipped").get("message")
    # altered: the integrity testcase fails
    (out.report_dir / "report.md").write_text("edited")
    assert check(out.decision_path, "--junit", str(xml_path)).exit_code == 1
    suite = ET.parse(xml_path).getroot()
    assert "report.md" in next(suite.iter("testcase")).find("failure").get("message")
