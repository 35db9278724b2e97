"""``gate check --junit``: the check as JUnit XML, green exactly when the check exits 0.

One ``integrity`` testcase (digests, files, re-derivation, ledger, signatures: any problem
fails it), one ``decision`` testcase (fails on a refusal: reject, a first approval under
``--require-baseline``, another gate file than ``--policy``; its output says "first approval"
when it is one), then one testcase per gate (a failure per failed threshold, skipped for a
skipped gate, and each change bound a first approval did not evaluate listed as such).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any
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


def _as_list(value: Any) -> list[dict[str, Any]]:
    """The objects in ``value`` when it is a list (a report that failed its checks may hold anything)."""
    return [x for x in value if isinstance(x, dict)] if isinstance(value, list) else []


def _text(value: Any, default: str = "") -> str:
    return default if value is None else str(value)


def write_junit(path: Path, result: CheckResult) -> None:
    """The JUnit file for ``result``. The gates are read from report.json as it is on disk: when
    the check found it altered, a gate entry may lack any key, so each is read with a default
    (the integrity testcase has already failed)."""
    decision = result.decision if isinstance(result.decision, dict) else {}
    report = result.report if isinstance(result.report, dict) else {}
    run_id = _text(decision.get("run_id"), "unknown")
    gates = _as_list(report.get("gates"))
    first = result.parsed is not None and result.parsed.first_approval
    suite = ET.Element("testsuite", name=f"ilgate.{run_id}")
    failures = _integrity(suite, result) + _decision(suite, result)
    skipped = 0
    for g in gates:
        case = ET.SubElement(suite, "testcase", classname="ilgate.gates", name=_text(g.get("gate"), "?"))
        status = g.get("status")
        if status == "skipped":
            skipped += 1
            ET.SubElement(case, "skipped", message=_text(g.get("reason")))
            continue
        thresholds = _as_list(g.get("thresholds"))
        bad = [t for t in thresholds if t.get("verdict") == "fail"]
        owner = _text(g.get("owner"), "?")
        for t in bad:
            message = f"{_text(t.get('bound'), '?')}: got {_text(t.get('value'))}"
            ET.SubElement(case, "failure", message=message,
                          type=f"threshold (owner: {owner})").text = _text(t.get("reason"))
        if status != "pass":  # "fail", or no status the check could read: never a green gate
            failures += 1
            if not bad:
                unread = f"no readable status ({str(status)[:40]!r})"
                reason = g.get("reason") or ("failed" if status == "fail" else unread)
                ET.SubElement(case, "failure", message=_text(reason), type="gate")
        lines = [f"not evaluated ({FIRST_APPROVAL}): {_text(t.get('bound'))}" if first else
                 f"not evaluated: {_text(t.get('bound'))} ({_text(t.get('reason'))})"
                 for t in thresholds if t.get("verdict") == "not_evaluated"]
        metrics = g.get("metrics")
        lines += [f"{k} = {v}" for k, v in sorted((metrics if isinstance(metrics, dict) else {}).items())]
        ET.SubElement(case, "system-out").text = "\n".join(lines)
    suite.set("tests", str(len(gates) + 2))
    suite.set("failures", str(failures))
    suite.set("errors", "0")
    suite.set("skipped", str(skipped))
    ET.indent(suite)
    atomic_write_bytes(Path(path), ET.tostring(suite, encoding="utf-8", xml_declaration=True) + b"\n")
