"""The promotion ledger: ``manifests/ledger.jsonl``, append-only, hash-chained, signed.

Each line is one approved checkpoint. It carries its position (``seq``), the digest of the
line before it (``prev``, the head it was appended to) and its own digest, so deleting,
reordering or editing any line breaks the chain, which :meth:`Ledger.entries` reports as an
``IntegrityError``. A chain alone can be rebuilt by anyone who can write the file; so an entry
written with a signing key also carries the Ed25519 signature of its decision's statement
(ilgate.signing: the decision's digest and format, first approval, baseline, rollback target,
ladder, task, rung, run, checkpoint, release, processor, gate file, report, run options, ``seq``
and ``prev``): a rewrite, relabelling, reorder or removal before a signed entry breaks that
signature, and :func:`verify_signatures` says so. Entries signed before ``ilgate.statement/2``
verify over the fields they signed; :meth:`LedgerEntry.unauthenticated` names the others.
What no signature can show is a removal of the newest entries (the rest is still a signed
chain): a CI that keeps the expected head (``ilgate ladder status`` prints it) catches that
with ``gate check --ledger-head``. Entries written before signing stay readable, unsigned.

The file format — the chain, the lock on append, and the torn-last-line rule (a torn line is
skipped with a warning and set aside as ``ledger.jsonl.torn-<sha256>`` by the next append; any
other bad line is an IntegrityError naming its line) — is :mod:`ilgate.chain`'s, shared with the
attempt log (:mod:`ilgate.attempts`).

The rollback target of a new decision is :func:`previous_approved`: the last approved
checkpoint of the same ladder and task. The runner looks it up once per run and hands it to
the decision and to the hardware trial card, so the two always name the same checkpoint; the
append checks it again under the lock (a promotion recorded meanwhile makes it stale: refused),
so an entry's rollback target is always :func:`rollback_at` its own position, which is how
``gate check`` re-derives it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
from pydantic import Field, model_validator

from ilgate.chain import GENESIS, ChainedLog, ChainEntry, TornTail
from ilgate.decision import Decision, LedgerPosition, RollbackTarget, Signature, write_decision
from ilgate.errors import IntegrityError
from ilgate.signing import SigningKey, legacy_statement, statement, unauthenticated, verify

__all__ = ["GENESIS", "Ledger", "LedgerEntry", "SignedEntry", "TornTail", "previous_approved",
           "record_promotion", "rollback_at", "verify_signatures"]


class LedgerEntry(ChainEntry):
    ladder: str
    task: str
    stage: str = Field(description="the rung: the checkpoint's stage (bc, chunked, act, ...)")
    checkpoint_id: str
    release_id: str
    run_id: str
    decision_digest: str = Field(description="digest of the decision.json that approved it")
    decision_path: str
    baseline_id: str | None
    first_approval: bool = Field(description="promoted with no baseline: value bounds only")
    rollback_target: str | None = Field(description="checkpoint this one replaces (None for the first)")
    # Entries signed over ilgate.statement/2 also carry (None in earlier entries):
    decision_format: str | None = Field(None, description="the decision's format (ilgate.decision/3)")
    rollback: RollbackTarget | None = Field(None, description="the rollback target in full")
    run_options: dict[str, Any] | None = Field(None, description="the run options its evidence was made "
                                                                 "with (episodes, --only, --keep-going)")
    # What the signature covers beyond the fields above (None in entries written before signing).
    processor_id: str | None = None
    gate_file_digest: str | None = Field(
        None, description="sha256 of the gate file the decision was made under"
    )
    report_digest: str | None = None
    signature: Signature | None = Field(None, description="Ed25519 signature of statement(); None = unsigned")

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        """Entries written before first approvals say ``rubber_stamp``; with no baseline it was one."""
        if isinstance(data, dict) and "rubber_stamp" in data:
            data = dict(data)
            stamp = data.pop("rubber_stamp")
            data.setdefault("first_approval", bool(stamp) and data.get("baseline_id") is None)
        return data

    @property
    def position(self) -> LedgerPosition:
        return LedgerPosition(sequence=self.seq, previous=self.prev)

    def statement(self) -> dict[str, Any] | None:
        """What its signature covers (None for an entry written before signing); an entry with
        no ``decision_format`` was signed over ilgate.statement/1."""
        if self.processor_id is None or self.gate_file_digest is None or self.report_digest is None:
            return None
        if self.decision_format is None:
            return legacy_statement(checkpoint_id=self.checkpoint_id, release_id=self.release_id,
                                    processor_id=self.processor_id, gate_file_digest=self.gate_file_digest,
                                    report_digest=self.report_digest, decision="promote",
                                    ledger_sequence=self.seq, ledger_previous=self.prev)
        return statement(
            decision_format=self.decision_format, decision_digest=self.decision_digest, decision="promote",
            first_approval=self.first_approval, baseline_id=self.baseline_id,
            rollback_target=self.rollback.model_dump(mode="json") if self.rollback else None,
            ladder=self.ladder, task=self.task, stage=self.stage, run_id=self.run_id,
            checkpoint_id=self.checkpoint_id, release_id=self.release_id, processor_id=self.processor_id,
            gate_file_digest=self.gate_file_digest, report_digest=self.report_digest,
            run_options=self.run_options, ledger_sequence=self.seq, ledger_previous=self.prev)

    def unauthenticated(self) -> tuple[str, ...]:
        """The fields a reader acts on that its signature does not cover (all, unsigned)."""
        stmt = self.statement()
        if self.signature is None or stmt is None:
            return ("every field",)
        return unauthenticated(stmt)

    def as_rollback(self) -> RollbackTarget:
        """This entry as the rollback target a new decision names."""
        return RollbackTarget(checkpoint_id=self.checkpoint_id, stage=self.stage, run_id=self.run_id,
                              ledger_seq=self.seq, ledger_digest=self.digest)


class Ledger(ChainedLog[LedgerEntry]):
    """``manifests/ledger.jsonl``: one entry per recorded promotion."""

    entry_model = LedgerEntry
    what = "ledger"
    appender = "promotion"

    def find(self, decision_digest: str) -> LedgerEntry | None:
        """The newest entry recording that decision."""
        return next((e for e in reversed(self.entries()) if e.decision_digest == decision_digest), None)

    # ---- writing ------------------------------------------------------------------------
    def append_promotion(self, decision: Decision, decision_path: str,
                         key: SigningKey | None = None) -> LedgerEntry:
        """Record a ``promote`` decision, signed with ``key`` when one is given.

        Idempotent: a decision already recorded is not recorded again, unless it was recorded
        unsigned and now comes with a key (the new entry carries the signature)."""
        if decision.decision != "promote":
            raise ValueError(f"only a promote decision enters the ledger, got {decision.decision!r}")
        with self._locked():
            entries = self._read_to_append()
            for e in reversed(entries):
                if e.decision_digest == decision.digest and (e.signature is not None or key is None):
                    return e
            due = rollback_at(entries, decision.ladder, decision.task, decision.checkpoint_id)
            if decision.rollback_target != (due.as_rollback() if due else None):
                named = decision.rollback_target.checkpoint_id if decision.rollback_target else "none"
                raise IntegrityError(
                    f"decision {decision.run_id} names rollback target {named}, but the ledger's last "
                    f"approved checkpoint of {decision.ladder}/{decision.task} is now "
                    f"{due.checkpoint_id if due else 'none'} (recorded while the run ran): run the gates "
                    "again")
            position = LedgerPosition(
                sequence=len(entries), previous=entries[-1].digest if entries else GENESIS
            )
            signature = (Signature(**key.sign(decision.statement(position))) if key is not None else None)
            draft = LedgerEntry.model_construct(
                seq=position.sequence,
                prev=position.previous,
                ladder=decision.ladder,
                task=decision.task,
                stage=decision.stage,
                checkpoint_id=decision.checkpoint_id,
                release_id=decision.release_id,
                run_id=decision.run_id,
                decision_digest=decision.digest,
                decision_path=decision_path,
                baseline_id=decision.baseline_id,
                first_approval=decision.first_approval,
                rollback_target=(
                    decision.rollback_target.checkpoint_id if decision.rollback_target else None
                ),
                decision_format=decision.format,
                rollback=decision.rollback_target,
                run_options=decision.run_options,
                processor_id=decision.processor_id,
                gate_file_digest=decision.gate_file_digest,
                report_digest=decision.report.digest,
                signature=signature,
                digest="",
            ).model_dump(mode="json")
            entry = self._sealed(draft)
            if key is not None and entry.statement() != decision.statement(position):
                raise IntegrityError(f"decision {decision.run_id}: its ledger entry would state another "
                                     "statement than the one signed")  # a field the entry lost
            self._write(entry)
            return entry

    # ---- summary ------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """Per ladder and task: the approved checkpoint per rung and the rollback chain."""
        entries, torn = self.read()
        ladders: dict[tuple[str, str], dict[str, Any]] = {}
        for e in entries:
            slot = ladders.setdefault((e.ladder, e.task), {"ladder": e.ladder, "task": e.task,
                                                           "rungs": {}, "chain": []})
            slot["rungs"][e.stage] = {"checkpoint_id": e.checkpoint_id, "run_id": e.run_id, "seq": e.seq,
                                      "first_approval": e.first_approval,
                                      "signed_by": e.signature.key_id if e.signature else None,
                                      "unauthenticated": list(e.unauthenticated())}
            if e.checkpoint_id in slot["chain"]:  # re-approved: it moves to the head
                slot["chain"].remove(e.checkpoint_id)
            slot["chain"].append(e.checkpoint_id)
        for slot in ladders.values():
            slot["chain"].reverse()  # newest first: each entry rolls back to the next
            slot["current"] = slot["chain"][0]
            slot["rollback_target"] = slot["chain"][1] if len(slot["chain"]) > 1 else None
        return {"ledger": str(self.path), "entries": len(entries),
                "head": entries[-1].digest if entries else GENESIS,
                "signed": sum(e.signature is not None for e in entries),
                "unsigned": sum(e.signature is None for e in entries),
                "torn_tail": torn.describe(self.path) if torn else None,
                "ladders": [ladders[k] for k in sorted(ladders)]}


def rollback_at(entries: list[LedgerEntry], ladder: str, task: str,
                candidate: str | None) -> LedgerEntry | None:
    """The one rule for "previous approved" after ``entries``: the newest entry of this ladder and
    task whose checkpoint is not ``candidate``. It is a new decision's rollback target and the
    trial card's rollback; ``gate check`` applies it to the entries before a promotion's own."""
    for entry in reversed(entries):
        if entry.ladder == ladder and entry.task == task and entry.checkpoint_id != candidate:
            return entry
    return None


def previous_approved(ledger: Ledger, ladder: str, task: str, candidate: str | None) -> LedgerEntry | None:
    """:func:`rollback_at` the ledger's end. Reading the entries verifies the chain (IntegrityError)."""
    return rollback_at(ledger.entries(), ladder, task, candidate)


def record_promotion(ledger: Ledger, decision: Decision, decision_file: Path, decision_path: str,
                     key: SigningKey | None = None) -> tuple[Decision, LedgerEntry]:
    """Append a promote decision to the ledger (signed with ``key``) and rewrite its
    decision.json sealed with the entry's position and signature. Its digest is unchanged, so
    a crash between the two leaves a decision the entry still names; the entry's seal is the
    one ``gate check`` trusts."""
    entry = ledger.append_promotion(decision, decision_path, key)
    sealed = decision.sealed(entry.position, entry.signature)
    write_decision(decision_file, sealed)
    return sealed, entry


class SignedEntry(Protocol):
    """A chained entry that may carry a signature of its statement (a ledger or an attempt entry)."""

    @property
    def seq(self) -> int: ...
    @property
    def checkpoint_id(self) -> str: ...
    @property
    def signature(self) -> Signature | None: ...
    def statement(self) -> dict[str, Any] | None: ...


def verify_signatures(entries: Sequence[SignedEntry], trusted: Mapping[str, Ed25519PublicKey],
                      what: str = "ledger entry") -> list[str]:
    """Every signed entry must verify with a trusted key, and once one entry is signed every
    later one must be too (an unsigned entry after signed ones was not written by a key holder)."""
    problems, signed_before = [], None
    for e in entries:
        stmt = e.statement()
        if e.signature is None or stmt is None:
            if signed_before is not None:
                problems.append(f"{what} {e.seq} ({e.checkpoint_id}) is unsigned, after entry "
                                f"{signed_before} was signed")
            continue
        try:
            verify(stmt, e.signature.model_dump(), trusted)
        except IntegrityError as exc:
            problems.append(f"{what} {e.seq} ({e.checkpoint_id}): "
                            + str(exc).replace("the decision", "the entry", 1))
        signed_before = e.seq
    return problems
