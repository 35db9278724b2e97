"""``ilgate gate check``: is a decision intact, authentic, consistent, and does it promote?

What it verifies, in order:

1. **Digests and files.** The decision's digest, the report's digest, and the sha256 of every
   file the decision and report reference (checkpoint manifest and files, baseline, release
   manifest and the release files it lists, processor manifest, the gate file as used, gate
   artifacts, the HTML/Markdown renderings).
2. **Re-derivation.** Every threshold the report records is re-judged with
   :func:`ilgate.verdicts.evaluate` against the gate-file snapshot beside it, on the values the
   report records; the gate statuses must follow; and the decision is rebuilt from the report by
   the one rule (:mod:`ilgate.decision`) and must equal the recorded one.
3. **The ledger.** The whole chain (only a last line without its newline can be torn); a
   promotion must be recorded there, its entry naming the same checkpoint, release, processor,
   gate file, report, rung, baseline, first approval and rollback target; the rollback target is
   re-derived from the ledger (:func:`ilgate.ledger.rollback_at` the entries before the
   promotion's own; for a reject, an entry of its ladder and task); with ``ledger_head``, that
   entry must still be in the chain. With ``require_recorded=False`` (a ladder's seed runs, which
   the ladder gates unrecorded) an unsealed promotion may be absent, and is then checked as an
   unrecorded decision: its rollback target against the ledger, its signature at no position.
4. **The attempt log** (a decision that records its attempt; ilgate.attempts.check_attempt). Its
   chain and counting rule; an entry for this run with this decision, naming the same facts; the
   earlier attempts of the checkpoint before it exactly the decision's (none hidden, removed or
   reordered); the ledger head it was appended at still in the ledger; a promote within the
   attempts allowed. A promotion that records no attempt (made before the log) is a note, and a
   refusal under ``require_attempts``.
5. **Signatures** (with ``trusted_keys``). Only the current decision format, whose statement
   covers every field acted on (ilgate.signing); the statement — for a promotion at its ledger
   position — must carry a valid signature by a trusted key, and so must every signed entry of
   the ledger and of the attempt log, with no unsigned entry after a signed one, and the
   decision's own attempt entry.

Then what is intact may still be refused: a reject; a first approval under ``require_baseline``;
a decision made under another gate file than ``policy_sha256``, or with run options that file
does not let vary (``--episodes`` unless ``[ladder] allow_overrides`` names it; ``--only`` leaving
a gate out). The CLI maps: a problem -> 1, else a refusal -> 3, else 0.

What it cannot see: without ``trusted_keys``, anyone who can write the workspace can rewrite
every file and every unkeyed digest consistently. With them, a holder of a trusted private key
can sign anything; the newest ledger entries can be removed (the rest is still a signed chain)
unless ``ledger_head`` pins them; and the renderings and the decision's prose are checked by
digest and re-derivation, not by the signature.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
from pydantic import ValidationError

from ilgate.attempts import AttemptEntry, AttemptLog, check_attempt
from ilgate.decision import FIRST_APPROVAL, FORMAT, Decision, decision_digest, read_decision, rederive
from ilgate.errors import IlgateError, IntegrityError
from ilgate.fsio import loads_json, read_json
from ilgate.gate_file import GateFile, parse_gate_file
from ilgate.hashing import digest, file_sha256
from ilgate.ledger import GENESIS, Ledger, LedgerEntry, rollback_at, verify_signatures
from ilgate.report.digest import report_digest
from ilgate.report.provenance import resolve
from ilgate.signing import verify

LEGACY_ABSENT = ("processor_id", "gate_file_digest", "report_digest")
UNAUTHENTICATED = ("the decision is unauthenticated: its digests show it intact against accidents, not "
                   "against anyone who can write the workspace (pass --trusted-keys to require a signature)")
NO_ATTEMPTS = ("attempts not recorded (decision predates the attempt log, or was gated unrecorded, as "
               "`ladder run` gates a first approval)")
ATTEMPT_LOG = Path("manifests/attempts.jsonl")


@dataclass(frozen=True)
class CheckOptions:
    trusted_keys: Mapping[str, Ed25519PublicKey] | None = None  # None: signatures not required
    policy_sha256: str | None = None  # the gate file the decision must have been made under
    policy_path: str | None = None  # its name, for messages
    require_baseline: bool = False  # refuse a first approval
    ledger_head: str | None = None  # a head digest the ledger must still contain
    # False: a promotion may be absent from the ledger, as a ladder's seed runs are (gated with
    # record=False; the ladder records only the rung it approves). It is then checked as the
    # unrecorded decision it is: its signature at no ledger position.
    require_recorded: bool = True
    require_attempts: bool = False  # refuse a promotion that records no attempt (made before the log)


@dataclass
class CheckResult:
    decision_path: Path
    decision: dict[str, Any] | None = None  # decision.json as read
    parsed: Decision | None = None
    report: dict[str, Any] | None = None
    problems: list[str] = field(default_factory=list)  # altered, unreadable, unauthenticated -> exit 1
    refusals: list[str] = field(default_factory=list)  # intact but not a promotion CI accepts -> exit 3
    notes: list[str] = field(default_factory=list)  # warnings for stderr
    signed_by: str | None = None  # the trusted key that signed it (verified)
    entry: LedgerEntry | None = None  # a promotion's ledger entry
    attempt_entry: AttemptEntry | None = None  # the decision's own attempt-log entry
    attempt_log: list[AttemptEntry] = field(default_factory=list)  # the attempt log, when it was checked
    gate_file: GateFile | None = None  # the gate file as used, parsed (when intact)
    files_checked: int = 0

    @property
    def intact(self) -> bool:
        return not self.problems

    @property
    def verdict(self) -> str | None:
        return self.decision.get("decision") if self.decision else None

    @property
    def exit_code(self) -> int:
        return 1 if self.problems else 3 if self.refusals else 0

    def attempts(self) -> dict[str, Any] | None:
        """The decision's attempt and its earlier ones, each with its episodes as the attempt log
        records them (None: the decision records no attempt)."""
        d = self.parsed
        if d is None or d.attempt is None:
            return None
        log = {e.seq: e for e in self.attempt_log}
        earlier = [{**e.model_dump(mode="json"), "episodes": (
                        {g: s.episodes for g, s in log[e.seq].seeds.items()} if e.seq in log else None)}
                   for e in d.attempt.earlier]
        return {"number": d.attempt.number, "allowed": d.attempt.allowed, "earlier": earlier,
                "seq": self.attempt_entry.seq if self.attempt_entry else None}

    def summary(self) -> str:
        """The decision in one line, as the console and the JUnit output give it."""
        d = self.parsed
        if d is None:
            return "unreadable"
        if d.summary:
            return d.summary
        return d.decision + (f" — {FIRST_APPROVAL}" if d.first_approval else "")


def _load_json(path: Path, what: str, problems: list[str]) -> dict[str, Any] | None:
    if not path.is_file():
        problems.append(f"{what} {path} is missing")
        return None
    try:
        value = loads_json(path.read_bytes())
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
    manifest = read_json(manifest_path, error=IntegrityError)
    base = resolve(root, ref["files_root"])
    for f in manifest.get("files", []):
        path = base / f["path"]
        files.result.files_checked += 1
        parts = Path(f["path"]).parts
        if (
            Path(f["path"]).is_absolute() or ".." in parts
        ):  # a manifest is input: never read outside the release
            files.result.problems.append(f"release manifest names a file outside the release: {f['path']!r}")
        elif not path.is_file():
            files.result.problems.append(f"release file {f['path']} is missing from {ref['files_root']}")
        elif path.stat().st_size != f["size"] or file_sha256(path) != f["sha256"]:
            files.result.problems.append(f"release file {f['path']} was altered")


def _check_files(files: _Files, d: Decision, report: dict[str, Any] | None, root: Path) -> Path | None:
    """Every referenced file; returns the gate-file snapshot when it is intact."""
    report_dir = Path(d.report.path).parent
    for g in (report or {}).get("gates", []):
        for a in g.get("artifacts", []):
            files.check(f"{g['gate']} artifact", (report_dir / a["path"]).as_posix(), a["sha256"])
    for name, ref in d.rendered.items():
        files.check(name, ref.path, ref.sha256)
    inputs = d.inputs
    _check_checkpoint(files, "checkpoint", inputs["checkpoint"], root)
    if inputs.get("baseline"):
        _check_checkpoint(files, "baseline", inputs["baseline"], root)
    _check_release(files, inputs["release"], root)
    files.check("processor manifest", inputs["processor"]["manifest"]["path"],
                inputs["processor"]["manifest"]["sha256"])
    snapshot = (report_dir / inputs["gate_file"]["snapshot"]).as_posix()
    return files.check("gate file (as used)", snapshot, inputs["gate_file"]["sha256"])


def _check_report(result: CheckResult, d: Decision, report: dict[str, Any]) -> bool:
    """The report's own digest and its link to the decision; True when it can be re-judged."""
    p = result.problems
    if report_digest(report) != report.get("digest") or report.get("digest") != d.report.digest:
        p.append(f"report {d.report.path} was altered (digest differs from the decision's)")
        return False
    if digest(report.get("inputs")) != d.inputs_digest:
        p.append("report inputs differ from the decision's inputs")
        return False
    return True


def _rederive(result: CheckResult, d: Decision, report: dict[str, Any], snapshot: Path) -> None:
    try:
        gate_file = result.gate_file = parse_gate_file(snapshot.read_bytes(),
                                                       source=f"gate file {snapshot.name} (as used)")
        result.problems += [f"re-derived: {m}" for m in rederive(d, report, gate_file)]
    except IlgateError as exc:
        result.problems.append(f"the decision cannot be re-derived from its report: {exc}")
    except (ValidationError, KeyError, TypeError, AttributeError) as exc:
        what = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        result.problems.append(f"report {d.report.path} is not a report the decision rule can read ({what})")


def _check_ledger(result: CheckResult, d: Decision, entries: list[LedgerEntry],
                  require_recorded: bool = True) -> None:
    p = result.problems
    by_seq = {e.seq: e for e in entries}
    if d.decision == "promote":
        entry = next((e for e in reversed(entries) if e.decision_digest == d.digest), None)
        if entry is None:
            if require_recorded or d.ledger is not None:  # a seal names a position: it must be there
                p.append("the promotion is not recorded in manifests/ledger.jsonl")
        else:
            result.entry = entry
            theirs = {"checkpoint_id": entry.checkpoint_id, "release_id": entry.release_id,
                      "run_id": entry.run_id, "stage": entry.stage, "ladder": entry.ladder,
                      "task": entry.task, "baseline_id": entry.baseline_id,
                      "first_approval": entry.first_approval,
                      "rollback_target": entry.rollback_target,
                      "processor_id": entry.processor_id, "gate_file_digest": entry.gate_file_digest,
                      "report_digest": entry.report_digest}
            mine = {**{k: getattr(d, k) for k in list(theirs)[:8]},
                    "rollback_target": d.rollback_target.checkpoint_id if d.rollback_target else None,
                    "processor_id": d.processor_id, "gate_file_digest": d.gate_file_digest,
                    "report_digest": d.report.digest}
            # Entries written before signing lack the last three (None): nothing to compare.
            differ = sorted(k for k in theirs if theirs[k] != mine[k]
                            and not (theirs[k] is None and k in LEGACY_ABSENT))
            if entry.decision_format is not None:
                differ += [k for k, a, b in (("decision format", entry.decision_format, d.format),
                                             ("run options", entry.run_options, d.run_options),
                                             ("rollback", entry.rollback, d.rollback_target)) if a != b]
            if differ:
                p.append(f"ledger entry {entry.seq} names another {', '.join(differ)} than the decision")
            if d.ledger is not None and d.ledger != entry.position:
                p.append(
                    f"the decision's seal names ledger position {d.ledger.sequence}, its entry is {entry.seq}"
                )
            elif d.ledger is not None and d.signature != entry.signature:
                p.append(f"the decision's signature is not the one its ledger entry {entry.seq} carries")
    elif d.ledger is not None:
        p.append("a reject names a ledger position (only promotions are recorded)")
    _check_rollback(result, d, entries, by_seq)


def _check_rollback(result: CheckResult, d: Decision, entries: list[LedgerEntry],
                    by_seq: dict[int, LedgerEntry]) -> None:
    """The rollback target, re-derived from the ledger rather than read from the decision."""
    target = d.rollback_target
    if result.entry is not None:  # a promotion: exactly the rule at its own position
        due = rollback_at(entries[:result.entry.seq], d.ladder, d.task, d.checkpoint_id)
        if target != (due.as_rollback() if due else None):
            named = f"{target.checkpoint_id} (ledger entry {target.ledger_seq})" if target else "none"
            result.problems.append(
                f"the rollback target {named} is not the ledger's last approved checkpoint of "
                f"{d.ladder}/{d.task} before entry {result.entry.seq}: "
                + (f"{due.checkpoint_id} (entry {due.seq})" if due else "none"))
        return
    if target is None:
        return
    e = by_seq.get(target.ledger_seq)
    if e is None or e.as_rollback() != target or (e.ladder, e.task) != (d.ladder, d.task) \
            or e.checkpoint_id == d.checkpoint_id:
        result.problems.append(f"the rollback target {target.checkpoint_id} (ledger entry "
                               f"{target.ledger_seq}) is not an approved checkpoint of {d.ladder}/{d.task} "
                               "in the ledger")


def _check_run_options(result: CheckResult, d: Decision, gate_file: GateFile, policy: str) -> None:
    """``--policy`` binds the evidence: a run option the gate file does not let vary is a refusal."""
    options = d.run_options or {}
    if options.get("episodes") is not None and "episodes" not in gate_file.allow_overrides:
        result.refusals.append(
            f"decision {d.run_id} was run with --episodes {options['episodes']}, and the gate file "
            f"{policy} prescribes its own episode counts ([ladder] allow_overrides does not name episodes)")
    if options.get("sequential") and "sequential" not in gate_file.allow_overrides:
        result.refusals.append(
            f"decision {d.run_id} was run with --sequential, and the gate file {policy} prescribes a fixed "
            "design ([ladder] allow_overrides does not name sequential)")
    only = options.get("only")
    if only is not None and set(only) != set(gate_file.order):
        left = [g for g in gate_file.order if g not in only]
        result.refusals.append(f"decision {d.run_id} was run with --only, leaving out {', '.join(left)}")


def _check_attempts(result: CheckResult, d: Decision, root: Path, ledger: list[LedgerEntry],
                    require_attempts: bool) -> None:
    """The decision's attempt against the attempt log (ilgate.attempts.check_attempt)."""
    if d.attempt is None:
        if d.decision == "promote" and require_attempts:
            result.refusals.append(f"decision {d.run_id}: {NO_ATTEMPTS}, and --require-attempts refuses a "
                                   "promotion that does not show how often its checkpoint was gated")
        elif d.decision == "promote":
            result.notes.append(f"{NO_ATTEMPTS}: nothing shows how often its checkpoint was gated "
                                "(--require-attempts refuses it)")
        return
    path = root / ATTEMPT_LOG
    if not path.is_file():
        result.problems.append(f"the decision is attempt {d.attempt.number} of {d.checkpoint_id}, but the "
                               f"workspace has no attempt log {ATTEMPT_LOG.as_posix()} (it was removed)")
        return
    try:
        entries, torn = AttemptLog(path).read()
    except IlgateError as exc:
        result.problems.append(str(exc))
        return
    if torn is not None:
        result.notes.append(f"{torn.describe(ATTEMPT_LOG)}; the next {AttemptLog.appender} sets it aside")
    result.attempt_log = entries
    result.attempt_entry, problems = check_attempt(d, entries, ledger)
    result.problems += problems


def _check_attempt_signatures(result: CheckResult, trusted: Mapping[str, Ed25519PublicKey]) -> None:
    entry = result.attempt_entry
    if entry is not None and entry.signature is None:
        result.problems.append(f"the decision's attempt entry {entry.seq} is unsigned, and --trusted-keys "
                               "requires a signature (gate run --signing-key or ILGATE_SIGNING_KEY)")
    result.problems += verify_signatures(result.attempt_log, trusted, what="attempt entry")


def _check_signature(result: CheckResult, d: Decision, entries: list[LedgerEntry],
                     trusted: Mapping[str, Ed25519PublicKey], require_recorded: bool = True) -> None:
    if d.decision == "promote" and result.entry is None and (d.ledger is not None or require_recorded):
        return  # not recorded: already a problem, and there is no position to verify at
    signature, position = (
        (result.entry.signature, result.entry.position) if result.entry else (d.signature, None)
    )
    if signature is None:
        result.problems.append("the decision is unsigned, and --trusted-keys requires a signature "
                               "(gate run --signing-key or ILGATE_SIGNING_KEY)")
    else:
        try:
            result.signed_by = verify(d.statement(position), signature.model_dump(), trusted)
        except IlgateError as exc:
            result.problems.append(str(exc))
    result.problems += verify_signatures(entries, trusted)
    unsigned = [e.seq for e in entries if e.signature is None]
    if unsigned and not result.problems:
        pinned = (
            "; the signed entry after them pins them by its chain" if len(unsigned) < len(entries) else ""
        )
        result.notes.append(
            f"the ledger's first {len(unsigned)} entr{'y is' if len(unsigned) == 1 else 'ies are'} "
            f"unsigned (written before signing){pinned}"
        )


def check_decision(decision_path: Path, options: CheckOptions = CheckOptions()) -> CheckResult:
    decision_path = Path(decision_path)
    result = CheckResult(decision_path=decision_path)
    p = result.problems
    raw = _load_json(decision_path, "decision", p)
    if raw is None:
        return result
    result.decision = raw
    if decision_digest(raw) != raw.get("digest"):
        p.append(f"decision {decision_path} was altered (its digest no longer matches its content)")
        return result  # nothing it references can be trusted
    try:
        d = result.parsed = read_decision(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(x) for x in err["loc"]) or "decision"
        p.append(f"decision {decision_path} is not a decision ilgate reads ({where}: {err['msg']})")
        return result
    root = _find_root(decision_path)

    report = _load_json(resolve(root, d.report.path), "report", p)
    rejudge = report is not None and _check_report(result, d, report)
    result.report = report
    if digest(d.inputs) != d.inputs_digest:
        p.append("decision inputs digest does not match")
    try:
        snapshot = _check_files(_Files(root, result), d, report, root)
    except (KeyError, TypeError, AttributeError, ValueError) as exc:  # consistently digested, still malformed
        p.append(f"decision {decision_path} references its inputs in a form ilgate does not read "
                 f"({type(exc).__name__}: {exc})")
        return result
    if rejudge and snapshot is not None:
        _rederive(result, d, report, snapshot)

    try:
        entries, torn = Ledger(root / "manifests" / "ledger.jsonl").read()
    except IlgateError as exc:
        p.append(str(exc))
        return result
    if torn is not None:
        result.notes.append(
            torn.describe(Path("manifests/ledger.jsonl")) + "; the next promotion sets it aside"
        )
    _check_ledger(result, d, entries, options.require_recorded)
    _check_attempts(result, d, root, entries, options.require_attempts)
    head = options.ledger_head
    if head is not None and head != GENESIS and all(e.digest != head for e in entries):
        p.append(f"manifests/ledger.jsonl does not contain the expected head {head[:12]}…: it was "
                 "truncated or rewritten")
    if options.trusted_keys is not None:
        if d.format != FORMAT:
            p.append(f"decision format {d.format} is signed over fewer fields than CI acts on (not its "
                     "first approval, baseline, rollback target, rung or run options): --trusted-keys "
                     f"accepts {FORMAT} only; decide again with `ilgate gate run`")
        _check_signature(result, d, entries, options.trusted_keys, options.require_recorded)
        _check_attempt_signatures(result, options.trusted_keys)
    else:
        result.notes.append(UNAUTHENTICATED)

    if d.decision != "promote":
        result.refusals.append(f"decision {d.run_id} is reject: " + "; ".join(d.blocking))
    if options.require_baseline and d.first_approval:
        result.refusals.append(f"decision {d.run_id} is a {FIRST_APPROVAL}, and --require-baseline "
                               "refuses a promotion that was not compared with a baseline")
    if options.policy_sha256 is not None and d.gate_file_digest != options.policy_sha256:
        result.refusals.append(
            f"decision {d.run_id} was made under gate file {d.inputs['gate_file']['path']} "
            f"(sha256 {d.gate_file_digest[:12]}), not under --policy "
            f"{options.policy_path or 'file'} (sha256 {options.policy_sha256[:12]})"
        )
    elif options.policy_sha256 is not None and result.gate_file is not None:
        _check_run_options(result, d, result.gate_file, options.policy_path or "file")
    return result
