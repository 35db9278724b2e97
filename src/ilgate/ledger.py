"""The promotion ledger: ``manifests/ledger.jsonl``, append-only, hash-chained.

Each line is one approved checkpoint. It carries the digest of the line before it
(``prev``), its position (``seq``) and its own digest, so deleting, reordering or editing
any line breaks the chain, which :meth:`Ledger.entries` reports as an ``IntegrityError``.
The rollback target of a new decision is :func:`previous_approved`: the last approved
checkpoint of the same ladder and task. The runner looks it up once per run and hands it to
the decision and to the hardware trial card, so the two always name the same checkpoint.
"""

from __future__ import annotations

import fcntl
import json
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from pydantic import Field, ValidationError

from ilgate.contracts import Frozen
from ilgate.decision import Decision, RollbackTarget
from ilgate.errors import IntegrityError
from ilgate.fsio import append_line
from ilgate.hashing import canonical_json, digest, digest_without

GENESIS = "0" * 64  # the `prev` of the first entry


class LedgerEntry(Frozen):
    seq: int = Field(description="0-based position in the ledger")
    prev: str = Field(description="digest of the entry before (GENESIS for the first)")
    ladder: str
    task: str
    stage: str = Field(description="the rung: the checkpoint's stage (bc, chunked, act, ...)")
    checkpoint_id: str
    release_id: str
    run_id: str
    decision_digest: str = Field(description="digest of the decision.json that approved it")
    decision_path: str
    baseline_id: str | None
    rubber_stamp: bool
    rollback_target: str | None = Field(description="checkpoint this one replaces (None for the first)")
    digest: str = Field(description="digest of every other field")

    def as_rollback(self) -> RollbackTarget:
        """This entry as the rollback target a new decision names."""
        return RollbackTarget(checkpoint_id=self.checkpoint_id, stage=self.stage, run_id=self.run_id,
                              ledger_seq=self.seq, ledger_digest=self.digest)


class Ledger:
    def __init__(self, path: Path):
        self.path = Path(path)

    # ---- reading ------------------------------------------------------------------------
    def entries(self) -> list[LedgerEntry]:
        """Every entry, oldest first, after verifying the whole chain."""
        if not self.path.exists():
            return []
        out: list[LedgerEntry] = []
        prev = GENESIS
        for lineno, line in enumerate(self.path.read_text(encoding="utf-8").splitlines(), 1):
            if not line.strip():
                continue
            where = f"{self.path}:{lineno}"
            try:
                entry = LedgerEntry.model_validate(json.loads(line))
            except (json.JSONDecodeError, ValidationError) as exc:
                raise IntegrityError(f"ledger {where} is not a valid entry: "
                                     f"{str(exc).splitlines()[0]}") from exc
            if digest_without(entry.model_dump(mode="json")) != entry.digest:
                raise IntegrityError(f"ledger {where}: entry digest does not match its content "
                                     f"(edited after it was written)")
            if entry.prev != prev:
                raise IntegrityError(f"ledger {where}: chain broken, prev {entry.prev[:12]} is not "
                                     f"the digest of the entry before it ({prev[:12]})")
            if entry.seq != len(out):
                raise IntegrityError(f"ledger {where}: seq {entry.seq}, expected {len(out)} "
                                     "(an entry was removed or inserted)")
            out.append(entry)
            prev = entry.digest
        return out

    def find(self, decision_digest: str) -> LedgerEntry | None:
        return next((e for e in self.entries() if e.decision_digest == decision_digest), None)

    # ---- writing ------------------------------------------------------------------------
    @contextmanager
    def _locked(self) -> Iterator[None]:
        """An exclusive lock on the ledger file itself, so two runs cannot both append seq n."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def append_promotion(self, decision: Decision, decision_path: str) -> LedgerEntry:
        """Record a ``promote`` decision. Idempotent: the same decision is recorded once."""
        if decision.decision != "promote":
            raise ValueError(f"only a promote decision enters the ledger, got {decision.decision!r}")
        with self._locked():
            entries = self.entries()
            for e in entries:
                if e.decision_digest == decision.digest:
                    return e
            body = {
                "seq": len(entries), "prev": entries[-1].digest if entries else GENESIS,
                "ladder": decision.ladder, "task": decision.task, "stage": decision.stage,
                "checkpoint_id": decision.checkpoint_id, "release_id": decision.release_id,
                "run_id": decision.run_id, "decision_digest": decision.digest,
                "decision_path": decision_path,
                "baseline_id": decision.baseline_id, "rubber_stamp": decision.rubber_stamp,
                "rollback_target": (decision.rollback_target.checkpoint_id
                                    if decision.rollback_target else None),
            }
            entry = LedgerEntry(**body, digest=digest(body))
            append_line(self.path, canonical_json(entry.model_dump(mode="json")).decode("utf-8"))
            return entry

    # ---- summary ------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """Per ladder and task: the approved checkpoint per rung and the rollback chain."""
        entries = self.entries()
        ladders: dict[tuple[str, str], dict[str, Any]] = {}
        for e in entries:
            slot = ladders.setdefault((e.ladder, e.task), {"ladder": e.ladder, "task": e.task,
                                                           "rungs": {}, "chain": []})
            slot["rungs"][e.stage] = {"checkpoint_id": e.checkpoint_id, "run_id": e.run_id,
                                      "seq": e.seq, "rubber_stamp": e.rubber_stamp}
            if e.checkpoint_id in slot["chain"]:  # re-approved: it moves to the head
                slot["chain"].remove(e.checkpoint_id)
            slot["chain"].append(e.checkpoint_id)
        for slot in ladders.values():
            slot["chain"].reverse()  # newest first: each entry rolls back to the next
            slot["current"] = slot["chain"][0]
            slot["rollback_target"] = slot["chain"][1] if len(slot["chain"]) > 1 else None
        return {"ledger": str(self.path), "entries": len(entries),
                "head": entries[-1].digest if entries else None,
                "ladders": [ladders[k] for k in sorted(ladders)]}


def previous_approved(ledger: Ledger, ladder: str, task: str, candidate: str | None) -> LedgerEntry | None:
    """The one rule for "previous approved": the newest entry of this ladder and task whose
    checkpoint is not ``candidate``. It is a new decision's rollback target and the trial
    card's rollback. Reading the entries verifies the whole chain (IntegrityError)."""
    for entry in reversed(ledger.entries()):
        if entry.ladder == ladder and entry.task == task and entry.checkpoint_id != candidate:
            return entry
    return None
