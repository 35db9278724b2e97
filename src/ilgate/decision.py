"""The promotion decision: ``reports/<run_id>/decision.json``, and the rule that makes it.

``promote`` only when every gate of the gate file ran and passed, and the candidate was either
compared with a baseline (every change bound judged) or the gate file allows a **first
approval** (``[ladder] allow_first_approval = true``): promoted on its value bounds only, with
no baseline. Anything else — a failed threshold, a gate skipped after an earlier failure, a gate
left out with ``--only``, a gate that could not run, a change bound that could not be judged
against the baseline, a first approval the gate file does not allow — is ``reject``, with each
reason listed. The rollback target is the ladder's last approved checkpoint for the task.

A recorded run is also one **attempt** of its checkpoint (ilgate.attempts counts them in the
attempt log): the decision records its number, the attempts the gate file allows (``[ladder]
attempts``) and the earlier attempts, and an attempt past the allowed is ``reject`` however its
gates did — gating one checkpoint again with fresh seeds until it passes is not evidence.

:func:`decide` is that rule. ``gate run`` applies it to the gates' results; ``gate check``
applies it again to the report (:func:`rederive`, after re-judging every threshold against the
gate file as used) and refuses a decision that disagrees.

The decision's digest covers everything in it but its **seal**: where it sits in the ledger
(``ledger``: sequence and previous head, a promotion only) and its Ed25519 ``signature`` of
:meth:`Decision.statement`. The seal is added when the decision is recorded, so a decision keeps one
digest whether or not, and wherever, it was recorded; the signature covers the digest, every
field CI acts on and the position (ilgate.signing).

Earlier formats stay readable: ``ilgate.decision/1`` (``rubber_stamp``, before first approvals
and signatures) and ``ilgate.decision/2`` (signed over ``ilgate.statement/1``, which leaves first
approval, baseline, rollback target, rung and run options unsigned). They are re-derived field by
field from their report, never taken at their word, and ``gate check --trusted-keys`` refuses
them: only ``ilgate.decision/3`` is signed over everything it acts on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final, Literal

from pydantic import Field, SerializerFunctionWrapHandler, model_serializer, model_validator

from ilgate import LEGACY_EVALUATORS
from ilgate.fsio import atomic_write_json
from ilgate.gate_file import GateFile
from ilgate.hashing import canonical, digest, digest_without
from ilgate.signing import SigningKey, legacy_statement
from ilgate.signing import statement as signed_statement
from ilgate.verdicts import Frozen, GateResult, GateStatus, Rules, judge

FORMAT: Final = "ilgate.decision/3"
LEGACY_FORMAT = "ilgate.decision/1"  # rubber_stamp, no seal
SIGNED_V1_FORMAT = "ilgate.decision/2"  # signed over ilgate.statement/1
SEAL = ("ledger", "signature")  # outside the decision's digest; the signature covers what matters
FIRST_APPROVAL = "first approval: value bounds only, no baseline"


# ---- the decision -----------------------------------------------------------------------
class FailedThreshold(Frozen):
    gate: str
    metric: str
    bound: str = Field(description="the bound in words")
    value: float | None
    baseline: float | None
    owner: str = Field(description="who the failure returns to")
    reason: str


class GateOutcome(Frozen):
    gate: str
    status: GateStatus
    owner: str
    reason: str


class RollbackTarget(Frozen):
    """The checkpoint a rejected or failing deployment returns to (ilgate.ledger.previous_approved)."""

    checkpoint_id: str
    stage: str
    run_id: str
    ledger_seq: int
    ledger_digest: str


class FileRef(Frozen):
    path: str = Field(description="relative to the workspace root (absolute when outside it)")
    sha256: str


class ReportRef(Frozen):
    path: str
    digest: str = Field(description="the report's own digest (its hashed content)")


class LedgerPosition(Frozen):
    """Where a promotion sits in the ledger; signed, so a signature cannot be replayed elsewhere."""

    sequence: int = Field(description="the ledger entry's seq")
    previous: str = Field(description="the digest of the entry before it (the head it was appended to)")


class Signature(Frozen):
    algorithm: str
    key_id: str = Field(description="which trusted key signed (ilgate.signing.key_id)")
    signature: str = Field(description="base64 Ed25519 signature of the statement")


class RolloutSeeds(Frozen):
    """Where a gate's rollouts started and how many it ran: its seeds, summarised (the report has them)."""

    first_seed: int | None = Field(description="the first held-out seed it rolls out")
    episodes: int = Field(description="rollouts per arm")


class EarlierAttempt(Frozen):
    """An earlier recorded gate run of the same checkpoint (its first attempt-log entry)."""

    run_id: str
    decision: Literal["promote", "reject"]
    seq: int = Field(description="its entry in the attempt log")
    gate_file_sha256: str = Field(description="the gate file it was run under")


class AttemptRecord(Frozen):
    """Which attempt of its checkpoint a recorded run is (ilgate.attempts.attempt_at): in the
    report (hashed, outside the inputs the run id digests) and in the decision."""

    number: int = Field(ge=1, description="k: the distinct earlier run ids of the checkpoint, plus one")
    allowed: int = Field(ge=1, description="m: the gate file's [ladder] attempts")
    earlier: list[EarlierAttempt] = Field(description="the k - 1 earlier attempts, oldest first")
    seeds: dict[str, RolloutSeeds] = Field(description="each selected gate that rolls out: its seeds")

    def over(self) -> bool:
        return self.number > self.allowed


class Decision(Frozen):
    format: Literal["ilgate.decision/3", "ilgate.decision/2", "ilgate.decision/1"] = FORMAT
    run_id: str
    decision: Literal["promote", "reject"]
    summary: str = Field("", description="the decision in one line, e.g. 'promote — first approval: …'")
    first_approval: bool = Field(description="promoted with no baseline: value bounds only "
                                             "([ladder] allow_first_approval)")
    ladder: str
    task: str
    stage: str = Field(description="the candidate's rung")
    checkpoint_id: str
    release_id: str
    baseline_id: str | None
    gates: list[GateOutcome]
    failed_thresholds: list[FailedThreshold]
    not_evaluated: list[FailedThreshold]
    blocking: list[str] = Field(description="every reason the decision is not promote")
    rollback_target: RollbackTarget | None = Field(description="last approved checkpoint of this ladder/task")
    inputs: dict[str, Any] = Field(description="the report's input references and digests")
    inputs_digest: str
    report: ReportRef
    rendered: dict[str, FileRef] = Field(description="report.html / report.md as written")
    attempt: AttemptRecord | None = Field(None, description="which attempt of the checkpoint (None: an "
                                                            "unrecorded run, or made before attempts)")
    ledger: LedgerPosition | None = Field(None, description="seal: the promotion's ledger position")
    signature: Signature | None = Field(None, description="seal: Ed25519 signature of statement(); "
                                                          "None = unsigned")
    digest: str = Field(description="digest of everything but itself and the seal")

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        """An ``ilgate.decision/1`` payload: ``rubber_stamp`` meant "no baseline, or a change
        bound not evaluated"; of those, its promotions with no baseline were first approvals."""
        if isinstance(data, dict) and data.get("format") == LEGACY_FORMAT:
            data = dict(data)
            stamp = data.pop("rubber_stamp", False)
            data.pop("rubber_stamp_reasons", None)
            data.setdefault("first_approval", bool(stamp) and data.get("decision") == "promote"
                            and data.get("baseline_id") is None)
        return data

    @model_serializer(mode="wrap")
    def _absent_attempt(self, handler: SerializerFunctionWrapHandler) -> Any:
        """No ``attempt`` key when there is none, so a decision without one is the same bits, and
        the same digest, as before attempts existed."""
        data = handler(self)
        if isinstance(data, dict) and data.get("attempt") is None:
            data.pop("attempt", None)
        return data

    @property
    def processor_id(self) -> str:
        return self.inputs["processor"]["id"]

    @property
    def gate_file_digest(self) -> str:
        return self.inputs["gate_file"]["sha256"]

    @property
    def run_options(self) -> dict[str, Any] | None:
        """The run's options that shape the evidence (episodes, --only, --keep-going)."""
        return self.inputs.get("run_options")

    def statement(self, position: LedgerPosition | None) -> dict[str, Any]:
        """What the signature covers (ilgate.signing.STATEMENT_FIELDS); position None: not in the ledger.
        An ilgate.decision/2 was signed over the shorter ilgate.statement/1."""
        where = dict(ledger_sequence=position.sequence if position else None,
                     ledger_previous=position.previous if position else None)
        if self.format != FORMAT:
            return legacy_statement(checkpoint_id=self.checkpoint_id, release_id=self.release_id,
                                    processor_id=self.processor_id, gate_file_digest=self.gate_file_digest,
                                    report_digest=self.report.digest, decision=self.decision, **where)
        return signed_statement(
            decision_format=self.format, decision_digest=self.digest, decision=self.decision,
            first_approval=self.first_approval, baseline_id=self.baseline_id,
            rollback_target=self.rollback_target.model_dump(mode="json") if self.rollback_target else None,
            ladder=self.ladder, task=self.task, stage=self.stage, run_id=self.run_id,
            checkpoint_id=self.checkpoint_id, release_id=self.release_id, processor_id=self.processor_id,
            gate_file_digest=self.gate_file_digest, report_digest=self.report.digest,
            run_options=self.run_options, **where)

    def sealed(self, position: LedgerPosition | None, signature: Signature | None) -> "Decision":
        """This decision at ``position`` with ``signature`` (its digest does not change)."""
        return self.model_copy(update={"ledger": position, "signature": signature})

    def signed_by(self, key: SigningKey | None, position: LedgerPosition | None = None) -> "Decision":
        """Sealed at ``position`` and signed with ``key`` (None: left unsigned)."""
        sig = Signature(**key.sign(self.statement(position))) if key is not None else None
        return self.sealed(position, sig)


def decision_digest(payload: Mapping[str, Any]) -> str:
    """The digest a decision.json's content implies (compare with its ``digest`` field)."""
    if payload.get("format") in (FORMAT, SIGNED_V1_FORMAT):
        return digest_without(payload, "digest", *SEAL)
    return digest_without(payload)  # ilgate.decision/1: every key but the digest


def read_decision(payload: Mapping[str, Any]) -> Decision:
    """A decision.json's content as a Decision, either format (ValidationError when it is none)."""
    return Decision.model_validate(dict(payload))


def _threshold_rows(results: Sequence[GateResult], verdict: str) -> list[FailedThreshold]:
    return [FailedThreshold(gate=r.gate, metric=t.metric, bound=t.bound, value=t.value,
                            baseline=t.baseline, owner=r.owner, reason=t.reason)
            for r in results for t in r.thresholds if t.verdict == verdict]


def decide(results: Sequence[GateResult], *, baseline_id: str | None, allow_first_approval: bool,
           checkpoint_id: str,
           attempt: AttemptRecord | None = None) -> tuple[Literal["promote", "reject"], list[str]]:
    """The one rule: the verdict and every reason it is not promote."""
    blocking = []
    for r in results:
        if r.status == GateStatus.FAIL:
            blocking.append(f"gate {r.gate} failed (owner: {r.owner}): {r.reason}")
        elif r.status == GateStatus.SKIPPED:
            blocking.append(f"gate {r.gate} did not run: {r.reason}")
    if baseline_id is None:
        if not allow_first_approval:
            blocking.append("no baseline, and the gate file does not allow a first approval "
                            "([ladder] allow_first_approval): run with --baseline")
    else:
        blocking += [f"gate {r.gate}: {t.bound} could not be judged against baseline {baseline_id} "
                     f"({t.reason})" for r in results for t in r.not_evaluated]
    if attempt is not None and attempt.over():
        earlier = ", ".join(f"{e.run_id} ({e.decision})" for e in attempt.earlier)
        blocking.append(f"attempt {attempt.number} of the {attempt.allowed} this gate file allows for "
                        f"{checkpoint_id}: earlier attempts {earlier} (gating one checkpoint again until "
                        "it passes is not evidence: train another, or allow more with [ladder] attempts)")
    return ("reject" if blocking else "promote"), blocking


def _summary(verdict: str, first: bool, baseline_id: str | None, blocking: list[str]) -> str:
    if verdict == "promote":
        return (
            f"promote — {FIRST_APPROVAL}" if first else f"promote — every gate passed against {baseline_id}"
        )
    more = f" (and {len(blocking) - 1} more)" if len(blocking) > 1 else ""
    return f"reject — {blocking[0]}{more}"


def build_decision(*, report: dict[str, Any], report_rel: str, rendered: Mapping[str, Mapping[str, str]],
                   ladder: str, task: str, rollback: RollbackTarget | None,
                   allow_first_approval: bool) -> Decision:
    """The decision on a report (unsealed). ``allow_first_approval``: the gate file's ``[ladder]``."""
    results = [GateResult.model_validate(g) for g in report["gates"]]
    inputs = report["inputs"]
    ckpt, base = inputs["checkpoint"], inputs["baseline"]
    baseline_id = base["id"] if base else None
    attempt = AttemptRecord.model_validate(report["attempt"]) if report.get("attempt") is not None else None
    verdict, blocking = decide(results, baseline_id=baseline_id, allow_first_approval=allow_first_approval,
                               checkpoint_id=ckpt["id"], attempt=attempt)
    first = verdict == "promote" and baseline_id is None
    body = dict(
        run_id=report["run_id"], decision=verdict, summary=_summary(verdict, first, baseline_id, blocking),
        first_approval=first, ladder=ladder, task=task, stage=ckpt["stage"], checkpoint_id=ckpt["id"],
        release_id=ckpt["release_id"], baseline_id=baseline_id,
        gates=[GateOutcome(gate=r.gate, status=r.status, owner=r.owner, reason=r.reason) for r in results],
        failed_thresholds=_threshold_rows(results, "fail"),
        not_evaluated=_threshold_rows(results, "not_evaluated"),
        blocking=blocking,
        rollback_target=rollback,
        inputs=inputs, inputs_digest=digest(inputs),
        report=ReportRef(path=report_rel, digest=report["digest"]),
        rendered={k: FileRef(**v) for k, v in rendered.items()},
        attempt=attempt,
    )
    draft = Decision.model_construct(**body, ledger=None, signature=None, digest="").model_dump(mode="json")
    return Decision.model_validate({**draft, "digest": decision_digest(draft)})


def write_decision(path: Path, decision: Decision) -> Path:
    return atomic_write_json(path, decision.model_dump(mode="json"))


# ---- re-deriving a decision from its report --------------------------------------------------
def judging_rules(report: Mapping[str, Any], gate_file: GateFile) -> Rules:
    """The rules the report's thresholds were judged by: its evaluator version's method, at the
    level the gate file's attempts (and a ladder's rungs, for a first approval) give."""
    inputs = report["inputs"]
    # A ladder's own runs (no baseline) share the level among the rungs offered a first approval.
    share = (inputs.get("run_options") or {}).get("rungs", 1) if inputs.get("baseline") is None else 1
    return Rules(attempts=gate_file.attempts * int(share),
                 legacy=inputs.get("evaluator_version") in LEGACY_EVALUATORS)


def rejudge(report: Mapping[str, Any], gate_file: GateFile) -> list[str]:
    """Where the report's recorded verdicts disagree with its own numbers under ``gate_file``.

    Every gate of the gate file must be in the report, in order; each ran gate must record
    exactly the gate file's thresholds, each re-judged by :func:`ilgate.verdicts.evaluate` on the
    metric values the report records to the same verdict; a gate with a failing threshold must
    be recorded as failed. (A gate may fail on its own — e.g. the executor's invariant — with no
    failing threshold; that cannot be re-derived and needs no re-deriving: it only rejects.)
    """
    results = [GateResult.model_validate(g) for g in report["gates"]]
    problems = []
    names = [r.gate for r in results]
    if names != list(gate_file.order):
        problems.append(f"the report's gates ({', '.join(names) or 'none'}) are not the gate file's "
                        f"({', '.join(gate_file.order) or 'none'})")
    wanted = {g.name: g.thresholds for g in gate_file.gates}
    has_baseline = report["inputs"].get("baseline") is not None
    rules = judging_rules(report, gate_file)
    for r in results:
        if r.status == GateStatus.SKIPPED:
            if r.thresholds:
                problems.append(f"gate {r.gate} is recorded as skipped but judged thresholds")
            continue
        recorded = [canonical(t.threshold) for t in r.thresholds]
        if recorded != [canonical(t) for t in wanted.get(r.gate, ())]:
            problems.append(f"gate {r.gate}: the thresholds recorded are not the gate file's")
            continue
        judged_with_baseline = has_baseline and r.baseline_metrics is not None
        for t in r.thresholds:
            again = judge(t.threshold, r.metrics, r.baseline_metrics, has_baseline=judged_with_baseline,
                          paired=r.paired.get(t.metric), rules=rules)
            if again is None:
                problems.append(f"gate {r.gate}: {t.bound} was judged on {t.metric}, which the gate "
                                "did not record")
                continue
            if again.verdict != t.verdict or canonical([again.value, again.baseline]) != canonical(
                    [t.value, t.baseline]):
                problems.append(f"gate {r.gate}: {t.bound} is recorded as {t.verdict.value} on "
                                f"{t.value!r}, but the recorded metrics give {again.verdict.value} on "
                                f"{again.value!r}")
        if r.status == GateStatus.PASS and r.failed:
            problems.append(f"gate {r.gate} is recorded as passed with a failing threshold "
                            f"({r.failed[0].bound})")
    return problems


def rederive(recorded: Decision, report: dict[str, Any], gate_file: GateFile) -> list[str]:
    """Where ``recorded`` is not what the decision rule gives on ``report`` under ``gate_file``.

    Every field is rebuilt from the report by the one rule and compared, whatever the format: an
    earlier format is not taken at its word on any field it shares with the current one (its
    verdict is judged by the rule it was made under: /1 allowed every first approval).
    """
    problems = rejudge(report, gate_file)
    again = build_decision(report=report, report_rel=recorded.report.path,
                           rendered={k: v.model_dump() for k, v in recorded.rendered.items()},
                           ladder=report["ladder"]["name"], task=report["task"]["task"],
                           rollback=recorded.rollback_target,
                           allow_first_approval=gate_file.allow_first_approval
                           or recorded.format == LEGACY_FORMAT)
    if again.decision != recorded.decision:
        problems.append(f"the decision says {recorded.decision}, its report and gate file say "
                        f"{again.decision}" + (f" ({again.blocking[0]})" if again.blocking else ""))
    mine, theirs = again.model_dump(mode="json"), recorded.model_dump(mode="json")
    # An earlier format's prose (summary, blocking) followed its own rule; its facts did not.
    skip = ("digest", "format", *SEAL) + (("summary", "blocking") if recorded.format == LEGACY_FORMAT else ())
    # Both sides' keys: a field present on one side only (an attempt record) differs too.
    differ = sorted(k for k in mine.keys() | theirs.keys()
                    if k not in skip and canonical(mine.get(k)) != canonical(theirs.get(k)))
    if differ:
        problems.append(f"the decision's {', '.join(differ)} differ from what its report gives")
    attempt = again.attempt
    if attempt is not None and attempt.allowed != gate_file.attempts:
        problems.append(f"the decision allows {attempt.allowed} attempt(s), its gate file "
                        f"{gate_file.attempts} ([ladder] attempts)")
    if attempt is not None and len(attempt.earlier) != attempt.number - 1:
        problems.append(f"the decision is attempt {attempt.number}, but lists {len(attempt.earlier)} "
                        "earlier attempt(s)")
    if gate_file.name != recorded.ladder:
        problems.append(f"the decision names ladder {recorded.ladder!r}, its gate file {gate_file.name!r}")
    return problems
