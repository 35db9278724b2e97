"""``gate check --junit``: the check as JUnit XML, green exactly when the check exits 0.

One ``integrity`` testcase (digests, files, re-derivation, ledger, signatures: any problem
fails it), one ``decision`` testcase (fails on a refusal: reject, a first approval under
``--require-baseline``, another gate file than ``--policy``; its output says "first approval"
when it is one), then one testcase per gate (a failure per failed threshold, skipped for a
skipped gate, and each change bound a first approval did not evaluate listed as such).
"""

from __future__ import annotations

from pathlib import Path
from xml.etree import ElementTree as ET

from ilgate.decision import FIRST_APPROVAL
from ilgate.fsio import atomic_write_bytes
from ilgate.report.verify import CheckResult


def _integrity(suite: ET.Element, result: CheckResult) -> int:
    case = ET.SubElement(suite, "testcase", classname="ilgate.check", name="integrity")
    if result.problems:
        ET.SubElement(case, "failure", message=result.problems[0],
                      type="integrity").text = "\n".join(result.problems)
        return 1
    auth = (
        f"signed by {result.signed_by} (trusted)"
        if result.signed_by
        else "unauthenticated (no --trusted-keys)"
    )
    ET.SubElement(case, "system-out").text = f"{result.files_checked} files verified; {auth}"
    return 0


def _decision(suite: ET.Element, result: CheckResult) -> int:
    case = ET.SubElement(suite, "testcase", classname="ilgate.check", name="decision")
    ET.SubElement(case, "system-out").text = result.summary()
    if result.refusals:
        ET.SubElement(case, "failure", message=result.refusals[0],
                      type="refused").text = "\n".join(result.refusals)
        return 1
    return 0


def write_junit(path: Path, result: CheckResult) -> None:
    run_id = (result.decision or {}).get("run_id", "unknown")
    gates = (result.report or {}).get("gates", [])
    first = result.parsed is not None and result.parsed.first_approval
    suite = ET.Element("testsuite", name=f"ilgate.{run_id}")
    failures = _integrity(suite, result) + _decision(suite, result)
    skipped = 0
    for g in gates:
        case = ET.SubElement(suite, "testcase", classname="ilgate.gates", name=g["gate"])
        if g["status"] == "skipped":
            skipped += 1
            ET.SubElement(case, "skipped", message=g.get("reason", ""))
            continue
        bad = [t for t in g.get("thresholds", []) if t["verdict"] == "fail"]
        for t in bad:
            ET.SubElement(case, "failure", message=f"{t['bound']}: got {t['value']}",
                          type=f"threshold (owner: {g['owner']})").text = t.get("reason", "")
        if g["status"] == "fail":
            failures += 1
            if not bad:
                ET.SubElement(case, "failure", message=g.get("reason", "failed"), type="gate")
        lines = [f"not evaluated ({FIRST_APPROVAL}): {t['bound']}" if first else
                 f"not evaluated: {t['bound']} ({t.get('reason', '')})"
                 for t in g.get("thresholds", []) if t["verdict"] == "not_evaluated"]
        lines += [f"{k} = {v}" for k, v in sorted((g.get("metrics") or {}).items())]
        ET.SubElement(case, "system-out").text = "\n".join(lines)
    suite.set("tests", str(len(gates) + 2))
    suite.set("failures", str(failures))
    suite.set("errors", "0")
    suite.set("skipped", str(skipped))
    ET.indent(suite)
    atomic_write_bytes(Path(path), ET.tostring(suite, encoding="utf-8", xml_declaration=True) + b"\n")
