"""`gate check --junit` on a report.json whose gate entries were edited into any shape (issue 19 #7).

The check reports the alteration (exit 1) and the JUnit file is
still written: an entry without a `status` (a KeyError before), a gate entry that is not an
object, thresholds that are not a list. No gate the check could not read is ever green.
"""

from __future__ import annotations

import json
from xml.etree import ElementTree as ET

import pytest

from .test_verify import check, decide, ladder_text, ws  # noqa: F401 - ws is a fixture


def _edit_gates(report_path, edit) -> None:
    doc = json.loads(report_path.read_text())
    edit(doc["gates"])
    report_path.write_text(json.dumps(doc))


@pytest.mark.parametrize("edit, gate_failures", [
    pytest.param(lambda gates: gates[0].pop("status"), 1, id="no-status"),
    pytest.param(lambda gates: gates[0].update(status=["pass"]), 1, id="status-not-a-string"),
    pytest.param(lambda gates: gates[0].update(thresholds={"x": 1}), 0, id="thresholds-not-a-list"),
    pytest.param(lambda gates: gates.insert(0, 7), 0, id="gate-not-an-object"),
    pytest.param(lambda gates: gates[0].update(thresholds=[{"verdict": "fail"}], status="fail"), 1,
                 id="threshold-without-bound"),
])
def test_junit_of_an_edited_report(ws, tmp_path, edit, gate_failures):  # noqa: F811
    out = decide(ws, ladder_text())
    _edit_gates(out.report_dir / "report.json", edit)
    xml_path = tmp_path / "gates.xml"
    res = check(out.decision_path, "--junit", str(xml_path))
    assert res.exit_code == 1, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    suite = ET.parse(xml_path).getroot()
    cases = list(suite.iter("testcase"))
    assert cases[0].get("name") == "integrity" and cases[0].find("failure") is not None
    gate_cases = [c for c in cases if c.get("classname") == "ilgate.gates"]
    failed = sum(c.find("failure") is not None for c in gate_cases)
    assert failed == gate_failures
    assert suite.get("failures") == str(1 + gate_failures)  # integrity, and each unreadable gate
