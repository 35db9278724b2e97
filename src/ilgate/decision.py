"""The promotion decision: ``reports/<run_id>/decision.json``.

``promote`` only when every gate of the ladder ran and passed; anything else — a failed
threshold, a gate skipped after an earlier failure, a gate left out with ``--only``, a gate
that could not run — is ``reject``, with each reason listed. A decision made without a
baseline (or with a change bound that could not be evaluated) is marked ``rubber_stamp``:
it passed only the absolute bounds. The rollback target is the ladder's last approved
checkpoint for the task, from the ledger. The decision's digest covers everything in it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field

from ilgate.contracts import Frozen, GateResult, GateStatus
from ilgate.fsio import atomic_write_json
from ilgate.hashing import digest, digest_without

FORMAT = "ilgate.decision/1"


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


class Decision(Frozen):
    format: Literal["ilgate.decision/1"] = FORMAT
    run_id: str
    decision: Literal["promote", "reject"]
    rubber_stamp: bool = Field(description="no baseline, or a change bound was not evaluated")
    rubber_stamp_reasons: list[str]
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
    digest: str


def _threshold_rows(results: list[GateResult], verdict: str) -> list[FailedThreshold]:
    return [FailedThreshold(gate=r.gate, metric=t.metric, bound=t.bound, value=t.value,
                            baseline=t.baseline, owner=r.owner, reason=t.reason)
            for r in results for t in r.thresholds if t.verdict == verdict]


def build_decision(*, report: dict[str, Any], report_rel: str, rendered: dict[str, dict[str, str]],
                   ladder: str, task: str, rollback: RollbackTarget | None) -> Decision:
    results = [GateResult.model_validate(g) for g in report["gates"]]
    inputs = report["inputs"]
    ckpt, base = inputs["checkpoint"], inputs["baseline"]
    blocking = []
    for r in results:
        if r.status == GateStatus.FAIL:
            blocking.append(f"gate {r.gate} failed (owner: {r.owner}): {r.reason}")
        elif r.status == GateStatus.SKIPPED:
            blocking.append(f"gate {r.gate} did not run: {r.reason}")
    not_evaluated = _threshold_rows(results, "not_evaluated")
    stamp_reasons = []
    if base is None:
        stamp_reasons.append("no baseline checkpoint: the candidate was not compared with anything")
    stamp_reasons += [f"{t.gate}: {t.bound} not evaluated ({t.reason})" for t in not_evaluated
                      if base is not None]
    body = dict(
        run_id=report["run_id"], decision="reject" if blocking else "promote",
        rubber_stamp=bool(stamp_reasons), rubber_stamp_reasons=stamp_reasons,
        ladder=ladder, task=task, stage=ckpt["stage"], checkpoint_id=ckpt["id"],
        release_id=ckpt["release_id"], baseline_id=base["id"] if base else None,
        gates=[GateOutcome(gate=r.gate, status=r.status, owner=r.owner, reason=r.reason) for r in results],
        failed_thresholds=_threshold_rows(results, "fail"), not_evaluated=not_evaluated,
        blocking=blocking,
        rollback_target=rollback,
        inputs=inputs, inputs_digest=digest(inputs),
        report=ReportRef(path=report_rel, digest=report["digest"]),
        rendered={k: FileRef(**v) for k, v in rendered.items()},
    )
    draft = Decision.model_construct(**body, digest="").model_dump(mode="json")
    return Decision.model_validate({**draft, "digest": digest_without(draft)})


def decision_digest(payload: dict[str, Any]) -> str:
    """The digest a decision.json's content implies (compare with its ``digest`` field)."""
    return digest_without(payload)


def write_decision(path: Path, decision: Decision) -> Path:
    return atomic_write_json(path, decision.model_dump(mode="json"))
