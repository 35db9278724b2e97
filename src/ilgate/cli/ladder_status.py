"""`ilgate ladder status`: what the ledger approved, and whether its chain holds (ilgate.ledger)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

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
    """Approved checkpoint per rung (stage), the rollback chain and the head digest; verifies the chain."""
    ledger = Ledger(workspace(store).ledger)
    status = ledger.status()
    verified = trusted_keys is not None
    if verified:
        problems = verify_signatures(ledger.read()[0], load_trusted_keys(trusted_keys))
        if problems:
            raise IntegrityError("; ".join(problems))
    status["verified"] = verified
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
    emit(as_json, status, "\n".join(lines))
    if status["torn_tail"]:
        typer.echo(f"Warning: {status['torn_tail']}; the next promotion sets it aside", err=True)


def register(app: typer.Typer) -> None:
    app.command("status")(status_cmd)
