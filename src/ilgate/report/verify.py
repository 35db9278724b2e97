"""``ilgate gate check``: is a decision intact, and does it say promote?

Recomputes the decision's digest, the report's digest, and the sha256 of every file the
decision and report reference (checkpoint manifest and files, baseline, release manifest and
the release files it lists, processor manifest, the gate file as used, gate artifacts, the
HTML/Markdown renderings), checks that a promotion is recorded in an intact ledger, and
returns every problem found. The CLI maps: no problem + promote -> 0, no problem + reject -> 3,
any problem -> 1.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from ilgate.decision import decision_digest
from ilgate.errors import IlgateError
from ilgate.fsio import atomic_write_bytes
from ilgate.hashing import digest, file_sha256
from ilgate.ledger import Ledger
from ilgate.report.build import report_digest
from ilgate.report.provenance import resolve


@dataclass
class CheckResult:
    decision_path: Path
    decision: dict[str, Any] | None = None
    report: dict[str, Any] | None = None
    problems: list[str] = field(default_factory=list)
    files_checked: int = 0

    @property
    def intact(self) -> bool:
        return not self.problems

    @property
    def verdict(self) -> str | None:
        return self.decision.get("decision") if self.decision else None


def _load_json(path: Path, what: str, problems: list[str]) -> dict[str, Any] | None:
    if not path.is_file():
        problems.append(f"{what} {path} is missing")
        return None
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        problems.append(f"{what} {path} is not valid JSON ({exc})")
        return None
    if not isinstance(value, dict):
        problems.append(f"{what} {path} is not a JSON object (got {type(value).__name__})")
        return None
    return value


def _find_root(decision_path: Path) -> Path:
    """The workspace root holding ``reports/<run_id>/decision.json``."""
    here = decision_path.resolve().parent
    for folder in (here, *here.parents):
        if (folder / "manifests").is_dir() and (folder / "reports").is_dir():
            return folder
    raise IlgateError(f"{decision_path} is not inside an ilgate workspace (no manifests/ and "
                      "reports/ above it)")


class _Files:
    def __init__(self, root: Path, result: CheckResult):
        self.root, self.result = root, result

    def check(self, what: str, stored: str, sha256: str) -> Path | None:
        path = resolve(self.root, stored)
        self.result.files_checked += 1
        if not path.is_file():
            self.result.problems.append(f"{what} {stored} is missing")
            return None
        if file_sha256(path) != sha256:
            self.result.problems.append(f"{what} {stored} was altered (sha256 differs)")
            return None
        return path


def _rel(root: Path, path: Path) -> str:
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else path.as_posix()


def _check_checkpoint(files: _Files, role: str, ref: dict[str, Any], root: Path) -> None:
    files.check(f"{role} manifest", ref["manifest"]["path"], ref["manifest"]["sha256"])
    for f in ref["files"]:
        files.check(f"{role} file", f["path"], f["sha256"])
    folder = resolve(root, ref["folder"])
    if folder.is_dir():
        expected = {f["path"] for f in ref["files"]}
        extra = sorted(r for r in (_rel(root, p) for p in folder.rglob("*") if p.is_file())
                       if r not in expected)
        if extra:
            files.result.problems.append(f"{role} folder has files the report never saw: {', '.join(extra)}")


def _check_release(files: _Files, ref: dict[str, Any], root: Path) -> None:
    manifest_path = files.check("release manifest", ref["manifest"]["path"], ref["manifest"]["sha256"])
    if manifest_path is None:
        return
    # The release's files are listed with their digests in the manifest just verified.
    manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    base = resolve(root, ref["files_root"])
    for f in manifest.get("files", []):
        path = base / f["path"]
        files.result.files_checked += 1
        if not path.is_file():
            files.result.problems.append(f"release file {f['path']} is missing from {ref['files_root']}")
        elif path.stat().st_size != f["size"] or file_sha256(path) != f["sha256"]:
            files.result.problems.append(f"release file {f['path']} was altered")


def check_decision(decision_path: Path) -> CheckResult:
    decision_path = Path(decision_path)
    result = CheckResult(decision_path=decision_path)
    p = result.problems
    decision = _load_json(decision_path, "decision", p)
    if decision is None:
        return result
    result.decision = decision
    if decision_digest(decision) != decision.get("digest"):
        p.append(f"decision {decision_path} was altered (its digest no longer matches its content)")
        return result  # nothing it references can be trusted
    root = _find_root(decision_path)
    files = _Files(root, result)

    report_path = resolve(root, decision["report"]["path"])
    report = _load_json(report_path, "report", p)
    if report is not None:
        result.report = report
        if report_digest(report) != report.get("digest") or report.get("digest") != decision["report"]["digest"]:
            p.append(f"report {decision['report']['path']} was altered (digest differs from the decision's)")
        elif digest(report["inputs"]) != decision["inputs_digest"]:
            p.append("report inputs differ from the decision's inputs")
        for g in report.get("gates", []):
            for a in g.get("artifacts", []):
                files.check(f"{g['gate']} artifact", (Path(decision["report"]["path"]).parent / a["path"]).as_posix(),
                            a["sha256"])
    if digest(decision["inputs"]) != decision["inputs_digest"]:
        p.append("decision inputs digest does not match")
    for name, ref in decision.get("rendered", {}).items():
        files.check(name, ref["path"], ref["sha256"])

    inputs = decision["inputs"]
    _check_checkpoint(files, "checkpoint", inputs["checkpoint"], root)
    if inputs.get("baseline"):
        _check_checkpoint(files, "baseline", inputs["baseline"], root)
    _check_release(files, inputs["release"], root)
    files.check("processor manifest", inputs["processor"]["manifest"]["path"],
                inputs["processor"]["manifest"]["sha256"])
    snapshot = (Path(decision["report"]["path"]).parent / inputs["gate_file"]["snapshot"]).as_posix()
    files.check("gate file (as used)", snapshot, inputs["gate_file"]["sha256"])

    if decision["decision"] == "promote":
        try:
            entry = Ledger(root / "manifests" / "ledger.jsonl").find(decision["digest"])
        except IlgateError as exc:
            p.append(str(exc))
        else:
            if entry is None:
                p.append("the promotion is not recorded in manifests/ledger.jsonl")
    return result


def write_junit(path: Path, result: CheckResult) -> None:
    """One testcase per gate (failure per failed threshold, skipped for skipped gates), plus
    one `integrity` testcase for the digests and files."""
    run_id = (result.decision or {}).get("run_id", "unknown")
    gates = (result.report or {}).get("gates", [])
    suite = ET.Element("testsuite", name=f"ilgate.{run_id}")
    failures = skipped = 0
    integrity = ET.SubElement(suite, "testcase", classname="ilgate.check", name="integrity")
    if result.problems:
        failures += 1
        ET.SubElement(integrity, "failure", message=result.problems[0],
                      type="integrity").text = "\n".join(result.problems)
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
        props = ET.SubElement(case, "system-out")
        props.text = "\n".join(f"{k} = {v}" for k, v in sorted((g.get("metrics") or {}).items()))
    suite.set("tests", str(len(gates) + 1))
    suite.set("failures", str(failures))
    suite.set("errors", "0")
    suite.set("skipped", str(skipped))
    ET.indent(suite)
    atomic_write_bytes(Path(path), ET.tostring(suite, encoding="utf-8", xml_declaration=True) + b"\n")
