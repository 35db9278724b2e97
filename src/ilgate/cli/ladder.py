"""`ilgate ladder status`: the approved checkpoint per rung and the rollback chain."""

from __future__ import annotations

import typer

from ilgate.cli.common import JsonOpt, StoreOpt, emit, workspace

ladder_app = typer.Typer(help="The promotion ledger.", no_args_is_help=True)


@ladder_app.command("status")
def status_cmd(as_json: JsonOpt = False, store: StoreOpt = None) -> None:
    """Approved checkpoint per rung (stage) and the rollback chain; verifies the ledger's chain."""
    from ilgate.ledger import Ledger

    status = Ledger(workspace(store).ledger).status()
    lines = [f"ledger: {status['entries']} entries, chain intact"
             + (f", head {status['head'][:12]}" if status["head"] else "")]
    if not status["ladders"]:
        lines.append("no approved checkpoints yet")
    for lad in status["ladders"]:
        lines.append(f"ladder {lad['ladder']} / task {lad['task']}")
        for stage, rung in lad["rungs"].items():
            lines.append(f"  {stage:<16} {rung['checkpoint_id']}  (run {rung['run_id']}"
                         + (", rubber stamp" if rung["rubber_stamp"] else "") + ")")
        lines.append("  rollback chain: " + " -> ".join(lad["chain"]))
    emit(as_json, status, "\n".join(lines))


def register(app: typer.Typer) -> None:
    app.add_typer(ladder_app, name="ladder")
