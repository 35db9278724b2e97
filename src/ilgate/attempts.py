"""The attempt log: ``manifests/attempts.jsonl``, every recorded gate run of a checkpoint, rejects included.

Only promotions enter the ledger, so without this log a checkpoint could be gated again and again
with fresh seeds (another ``seed`` in the gate file, another ``--episodes``) until it passed, and
nothing would show the rejections: a policy of true success 0.5 is promoted 2.1 % of the time on
one try, 9.9 % within five. So every ``gate run`` that records (``run_gates(record=True)``) appends
one **attempt entry**: the run, its checkpoint, verdict and digests, its run options, where each
gate's rollouts started and how many it ran, its attempt number and the attempts its gate file
allows (``[ladder] attempts``).

**Counting** (:func:`attempt_at`, the one rule): an attempt's identity is its run id (a digest of
every input and the run options). A run is attempt k = the distinct earlier run ids of its
(ladder, task, checkpoint) in the log, plus one, under any gate file — editing the gate file for
fresh seeds does not reset the count, and each entry names the gate file it used. Re-running the
identical run is the same attempt: nothing is appended, unless its decision changed (a promotion of
another checkpoint recorded meanwhile moves its rollback target) or it now comes with a key, and
then the new entry repeats its number. The decision records its attempt (ilgate.decision), and one
past the allowed is ``reject``.

**The file** is :mod:`ilgate.chain`'s (hash chain, lock on append, the torn-last-line rule), and
reading it also re-applies the counting rule to every entry, so a removed, inserted or reordered
attempt is an IntegrityError even in a chain rebuilt around it. Each entry carries the ledger head
at the time it was appended, which binds the two chains: ``gate check`` refuses a head the ledger
no longer contains. With a signing key, each entry carries the Ed25519 signature of its statement
(``ilgate.attempt-statement/1``), which covers its position in the log.

:func:`check_attempt` is what ``gate check`` verifies of a decision against the log.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

from pydantic import Field

from ilgate.chain import GENESIS, ChainedLog, ChainEntry, TornTail
from ilgate.decision import Decision, EarlierAttempt, RolloutSeeds, Signature
from ilgate.errors import IntegrityError
from ilgate.ledger import LedgerEntry
from ilgate.signing import SigningKey, attempt_statement

Key = tuple[str, str, str]  # (ladder, task, checkpoint_id): what attempts are counted per


class AttemptEntry(ChainEntry):
    ledger_head: str = Field(description="the ledger's head digest when it was appended (GENESIS: empty)")
    ladder: str
    task: str
    stage: str
    checkpoint_id: str
    release_id: str
    run_id: str = Field(description="the attempt's identity")
    decision: Literal["promote", "reject"]
    decision_format: str
    decision_digest: str
    decision_path: str
    report_digest: str
    gate_file_digest: str = Field(description="sha256 of the gate file this attempt ran under")
    run_options: dict[str, Any] | None = Field(description="episodes, only, keep_going")
    seeds: dict[str, RolloutSeeds] = Field(description="each selected gate that rolls out: its seeds")
    attempt: int = Field(ge=1, description="k: which attempt of its checkpoint")
    attempts_allowed: int = Field(ge=1, description="m: its gate file's [ladder] attempts")
    signature: Signature | None = Field(None, description="Ed25519 signature of statement(); None = unsigned")

    @property
    def key(self) -> Key:
        return (self.ladder, self.task, self.checkpoint_id)

    def statement(self) -> dict[str, Any]:
        return attempt_statement(
            decision_format=self.decision_format, decision_digest=self.decision_digest,
            decision=self.decision, ladder=self.ladder, task=self.task, stage=self.stage, run_id=self.run_id,
            checkpoint_id=self.checkpoint_id, release_id=self.release_id, report_digest=self.report_digest,
            gate_file_digest=self.gate_file_digest, run_options=self.run_options,
            seeds={g: s.model_dump(mode="json") for g, s in self.seeds.items()}, attempt=self.attempt,
            attempts_allowed=self.attempts_allowed, attempt_sequence=self.seq, attempt_previous=self.prev,
            ledger_head=self.ledger_head)

    def as_earlier(self) -> EarlierAttempt:
        return EarlierAttempt(run_id=self.run_id, decision=self.decision, seq=self.seq,
                              gate_file_sha256=self.gate_file_digest)


def attempt_at(entries: Sequence[AttemptEntry], ladder: str, task: str, checkpoint_id: str,
               run_id: str) -> tuple[int, list[EarlierAttempt]]:
    """The one rule: run ``run_id`` of this checkpoint is attempt k = the distinct run ids of the
    checkpoint before its first entry (all of them, when it has none yet), plus one; and those
    earlier attempts, each as its first entry, oldest first."""
    firsts: dict[str, AttemptEntry] = {}
    for e in entries:
        if e.run_id == run_id:
            break
        if e.key == (ladder, task, checkpoint_id):
            firsts.setdefault(e.run_id, e)
    earlier = [e.as_earlier() for e in firsts.values()]
    return len(earlier) + 1, earlier


def _counted(entries: list[AttemptEntry], what: str) -> list[AttemptEntry]:
    """``entries`` when each one's attempt number is what the rule gives at its place (IntegrityError)."""
    runs: dict[Key, dict[str, int]] = {}
    for e in entries:
        seen = runs.setdefault(e.key, {})
        due = seen.get(e.run_id, len(seen) + 1)
        if e.attempt != due:
            raise IntegrityError(f"{what} entry {e.seq}: run {e.run_id} is recorded as attempt {e.attempt} "
                                 f"of {e.checkpoint_id}, the entries before it make it attempt {due} (an "
                                 "attempt was removed, inserted or reordered)")
        seen.setdefault(e.run_id, due)
    return entries


class AttemptLog(ChainedLog[AttemptEntry]):
    """``manifests/attempts.jsonl``: one entry per recorded gate run (see the module's docstring)."""

    entry_model = AttemptEntry
    what = "attempt log"
    appender = "recorded gate run"

    def read(self) -> tuple[list[AttemptEntry], TornTail | None]:
        """The chain's read, and the counting rule checked at every entry."""
        entries, torn = super().read()
        return _counted(entries, f"{self.what} {self.path}"), torn

    def record(self, decision: Decision, decision_path: str, ledger_head: str,
               key: SigningKey | None = None) -> AttemptEntry:
        """Append ``decision``'s attempt, signed with ``key`` when one is given; the entry already
        there when this decision of this run is recorded (and signed, or ``key`` is None).

        Refused (IntegrityError) when the log changed since the run read it: another run of the
        checkpoint recorded meanwhile makes the decision's attempt number stale."""
        mine = decision.attempt
        if mine is None:
            raise ValueError(f"decision {decision.run_id} records no attempt (an unrecorded run)")
        with self._locked():
            entries = self._read_to_append()
            for e in reversed(entries):
                if e.run_id == decision.run_id and e.decision_digest == decision.digest \
                        and (e.signature is not None or key is None):
                    return e
            number, earlier = attempt_at(entries, decision.ladder, decision.task, decision.checkpoint_id,
                                         decision.run_id)
            if (number, earlier) != (mine.number, mine.earlier):
                raise IntegrityError(
                    f"run {decision.run_id} was decided as attempt {mine.number} of "
                    f"{decision.checkpoint_id}, but the attempt log now makes it attempt {number} (another "
                    "run of it was recorded while it ran): run the gates again")
            body: dict[str, Any] = dict(
                seq=len(entries), prev=entries[-1].digest if entries else GENESIS, ledger_head=ledger_head,
                ladder=decision.ladder, task=decision.task, stage=decision.stage,
                checkpoint_id=decision.checkpoint_id, release_id=decision.release_id, run_id=decision.run_id,
                decision=decision.decision, decision_format=decision.format, decision_digest=decision.digest,
                decision_path=decision_path, report_digest=decision.report.digest,
                gate_file_digest=decision.gate_file_digest, run_options=decision.run_options,
                seeds=mine.seeds, attempt=mine.number, attempts_allowed=mine.allowed)
            unsigned = AttemptEntry.model_construct(**body, signature=None, digest="")
            signature = Signature(**key.sign(unsigned.statement())) if key is not None else None
            entry = self._sealed(AttemptEntry.model_construct(**body, signature=signature, digest="")
                                 .model_dump(mode="json"))
            self._write(entry)
            return entry

    def status(self) -> list[dict[str, Any]]:
        """Per checkpoint (ladder, task, checkpoint): the attempts used, the attempts its newest
        attempt's gate file allows, and each attempt's run and verdict, oldest first."""
        slots: dict[Key, dict[str, Any]] = {}
        for e in self.entries():
            slot = slots.setdefault(e.key, {"ladder": e.ladder, "task": e.task,
                                            "checkpoint_id": e.checkpoint_id, "stage": e.stage, "used": 0,
                                            "allowed": e.attempts_allowed, "attempts": []})
            if e.run_id not in (a["run_id"] for a in slot["attempts"]):
                slot["attempts"].append({"run_id": e.run_id, "decision": e.decision, "seq": e.seq})
                slot["used"] = len(slot["attempts"])
            slot["allowed"] = e.attempts_allowed
        return list(slots.values())


def check_attempt(d: Decision, entries: Sequence[AttemptEntry],
                  ledger: Sequence[LedgerEntry]) -> tuple[AttemptEntry | None, list[str]]:
    """What ``gate check`` verifies of a decision that records its attempt, against the attempt log
    (``entries``, read and so chain-verified) and the ledger: its entry (this run, this decision,
    the same facts), the earlier attempts the log holds before it — no attempt hidden, none removed
    or reordered — the ledger head it was appended at, and that a promote is within the allowed.
    Returns the entry (None: not found) and the problems, each one line."""
    mine = d.attempt
    if mine is None:
        raise ValueError(f"decision {d.run_id} records no attempt")
    problems: list[str] = []
    same_run = [e for e in entries if e.run_id == d.run_id]
    matching = [e for e in same_run if e.decision_digest == d.digest]
    if not matching:
        problems.append(
            f"run {d.run_id} is in the attempt log with another decision (entry {same_run[-1].seq}), not "
            "this one" if same_run else
            f"run {d.run_id} (attempt {mine.number} of {d.checkpoint_id}) is not in the attempt log "
            "manifests/attempts.jsonl: its entry was removed, or the log rewritten")
        return None, problems
    entry = next((e for e in reversed(matching) if e.signature is not None), matching[-1])
    number, earlier = attempt_at(entries, d.ladder, d.task, d.checkpoint_id, d.run_id)
    if number != mine.number:
        problems.append(f"the decision is attempt {mine.number} of {d.checkpoint_id}, the attempt log holds "
                        f"{number - 1} earlier attempt(s) of it before run {d.run_id}: an attempt entry was "
                        "removed, inserted or reordered")
    elif earlier != mine.earlier:
        def listed(attempts: list[EarlierAttempt]) -> str:
            return ", ".join(f"{e.run_id} {e.decision} at entry {e.seq}" for e in attempts)
        problems.append(f"the decision's earlier attempts of {d.checkpoint_id} ({listed(mine.earlier)}) are "
                        f"not the attempt log's ({listed(earlier)})")
    theirs = {"ladder": entry.ladder, "task": entry.task, "stage": entry.stage,
              "checkpoint_id": entry.checkpoint_id, "release_id": entry.release_id,
              "decision": entry.decision,
              "decision format": entry.decision_format, "report digest": entry.report_digest,
              "gate file": entry.gate_file_digest, "run options": entry.run_options, "seeds": entry.seeds,
              "attempt number": entry.attempt, "attempts allowed": entry.attempts_allowed}
    ours = {"ladder": d.ladder, "task": d.task, "stage": d.stage, "checkpoint_id": d.checkpoint_id,
            "release_id": d.release_id, "decision": d.decision, "decision format": d.format,
            "report digest": d.report.digest, "gate file": d.gate_file_digest, "run options": d.run_options,
            "seeds": mine.seeds, "attempt number": mine.number, "attempts allowed": mine.allowed}
    differ = [k for k in theirs if theirs[k] != ours[k]]
    if differ:
        problems.append(f"attempt entry {entry.seq} names another {', '.join(differ)} than the decision")
    if entry.ledger_head != GENESIS and all(e.digest != entry.ledger_head for e in ledger):
        problems.append(f"attempt entry {entry.seq} was appended at ledger head {entry.ledger_head[:12]}, "
                        "which manifests/ledger.jsonl no longer holds (the ledger truncated or rewritten)")
    if d.decision == "promote" and mine.over():
        problems.append(f"the decision promotes attempt {mine.number} of {d.checkpoint_id}, and its gate "
                        f"file allows {mine.allowed}")
    return entry, problems
