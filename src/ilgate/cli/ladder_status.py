"""`ilgate ladder status`: what the ledger approved, and whether its chain holds (ilgate.ledger); per
checkpoint, the attempts used of those allowed (ilgate.attempts)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilgate.attempts import AttemptLog
from ilgate.cli.common import JsonOpt, StoreOpt, emit, workspace
from ilgate.decision import FIRST_APPROVAL
from ilgate.errors import IntegrityError
from ilgate.ledger import Ledger, verify_signatures
from ilgate.signing import load_trusted_keys


def status_cmd(
    trusted_keys: Annotated[Path | None, typer.Option(
        "--trusted-keys", help="Also verify every signed entry against these public keys.")] = None,
    as_json: JsonOpt = False, store: StoreOpt = None,
) -> None:
    """Approved checkpoint per rung (stage), the rollback chain and the head digest; the attempts each
    checkpoint used; verifies both chains."""
    ws = workspace(store)
    ledger, log = Ledger(ws.ledger), AttemptLog(ws.attempts)
    status = ledger.status()
    attempts, torn = log.read()
    verified = trusted_keys is not None
    if trusted_keys is not None:
        trusted = load_trusted_keys(trusted_keys)
        problems = verify_signatures(ledger.read()[0], trusted) + verify_signatures(attempts, trusted,
                                                                                    what="attempt entry")
        if problems:
            raise IntegrityError("; ".join(problems))
    status["verified"] = verified
    status["attempts"] = {"log": str(log.path), "entries": len(attempts),
                          "signed": sum(e.signature is not None for e in attempts),
                          "torn_tail": torn.describe(log.path) if torn else None, "checkpoints": log.status()}
    # What is printed as verified must be what a verified signature covers: name the rest.
    partial = sorted({f for lad in status["ladders"] for r in lad["rungs"].values() if r["signed_by"]
                      for f in r["unauthenticated"]})
    signed = f"{status['signed']} signed" + (" and verified" if verified else "")
    unverified = "; signatures not verified: pass --trusted-keys" if status["signed"] and not verified else ""
    lines = [f"ledger: {status['entries']} entries ({signed}, {status['unsigned']} unsigned{unverified}), "
             "chain intact",
             f"head: {status['head']}"]
    if verified and partial:
        lines.append("some entries were signed before ilgate.statement/2: their "
                     f"{', '.join(partial)} are not covered by the signature (marked below)")
    if not status["ladders"]:
        lines.append("no approved checkpoints yet")
    for lad in status["ladders"]:
        lines.append(f"ladder {lad['ladder']} / task {lad['task']}")
        for stage, rung in lad["rungs"].items():
            notes = [f"run {rung['run_id']}"] + ([FIRST_APPROVAL] if rung["first_approval"] else [])
            if not rung["signed_by"]:
                notes.append("unsigned")
            elif not verified:
                notes.append(f"signed by {rung['signed_by']}, not verified")
            elif rung["unauthenticated"]:
                notes.append(f"signed by {rung['signed_by']}; unauthenticated: "
                             + ", ".join(rung["unauthenticated"]))
            else:
                notes.append(f"signed by {rung['signed_by']}, verified")
            lines.append(f"  {stage:<16} {rung['checkpoint_id']}  ({', '.join(notes)})")
        lines.append("  rollback chain: " + " -> ".join(lad["chain"]))
    tried = status["attempts"]
    lines.append(f"attempt log: {tried['entries']} entries ({tried['signed']} signed), chain intact"
                 if tried["entries"] else "attempt log: no recorded gate runs yet")
    for c in tried["checkpoints"]:
        runs = ", ".join(f"{a['run_id']} {a['decision']}" for a in c["attempts"])
        over = ", past the allowed" if c["used"] > c["allowed"] else ""
        lines.append(f"  {c['ladder']} / {c['task']}  {c['checkpoint_id']}  attempts used "
                     f"{c['used']}/{c['allowed']}{over}  ({runs})")
    emit(as_json, status, "\n".join(lines))
    if status["torn_tail"]:
        typer.echo(f"Warning: {status['torn_tail']}; the next promotion sets it aside", err=True)
    if tried["torn_tail"]:
        typer.echo(f"Warning: {tried['torn_tail']}; the next {AttemptLog.appender} sets it aside", err=True)


def register(app: typer.Typer) -> None:
    app.command("status")(status_cmd)
