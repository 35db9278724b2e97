"""`ilgate gate run` and `efficacy`: a few lines each over ilgate.gates and ilgate.efficacy."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilgate.cli.common import (
    ExecutorOpt,
    JsonOpt,
    RayAddressOpt,
    StoreOpt,
    WorkersOpt,
    emit,
    parallel_from,
    progress_bars,
    warn,
    workspace,
)
from ilgate.decision import FIRST_APPROVAL
from ilgate.efficacy.run import Arm, measure
from ilgate.efficacy.table import render_text
from ilgate.errors import GateFailed, UsageError
from ilgate.gates import GATES, runner
from ilgate.gates.sizing import sizing_warnings
from ilgate.signing import SIGNING_KEY_ENV, load_signing_key

SigningKeyOpt = Annotated[Path | None, typer.Option(
    "--signing-key", help=f"Ed25519 private key that signs the decision and its ledger entry "
                          f"(default: ${SIGNING_KEY_ENV}; `ilgate keys generate` makes one).")]


def run_cmd(
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="Candidate checkpoint id (or prefix).")],
    baseline: Annotated[
        str | None,
        typer.Option(
            "--baseline",
            help="Baseline checkpoint id; without one "
            "change bounds are not evaluated: a promotion is a first "
            "approval, if the gate file allows one.",
        ),
    ] = None,
    gates: Annotated[
        Path | None, typer.Option("--gates", help="Gate file (default: gates/ladder.toml).")
    ] = None,
    only: Annotated[
        str | None,
        typer.Option(
            "--only",
            help="Comma-separated gates to run; the others are "
            "recorded as not selected (the decision is then reject).",
        ),
    ] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", help="Rollouts per arm for gates that roll out.")
    ] = None,
    keep_going: Annotated[
        bool, typer.Option("--keep-going", help="Run every gate even after a failure.")
    ] = False,
    sequential: Annotated[
        bool, typer.Option("--sequential", help="Roll out in batches and stop as soon as every success bound "
                                                "is decided (anytime-valid bounds); --episodes is then the "
                                                "most it runs.")
    ] = False,
    signing_key: SigningKeyOpt = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    ray_address: RayAddressOpt = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Run the ladder's gates in order; write the report and decision (signed with a key);
    exit 3 on reject."""
    ws = workspace(store)
    parallel = parallel_from(workers, executor, ray_address)
    names = [n.strip() for n in only.split(",") if n.strip()] if only else None
    if only is not None and not names:
        raise UsageError("--only needs at least one gate name")
    key = load_signing_key(signing_key)  # before the run: a bad key fails in a second, not an hour
    inputs = runner.load_inputs(ws, checkpoint, baseline, gates)
    chosen = tuple(g for g in inputs.ladder.gates if names is None or g.name in names)  # what will run
    for line in sizing_warnings(inputs.ladder, chosen, GATES, episodes):
        typer.echo(f"Warning: {line}", err=True)
    out = runner.run_gates(
        inputs,
        only=names,
        episodes=episodes,
        keep_going=keep_going,
        progress=progress_bars(),
        signing_key=key,
        parallel=parallel,
        sequential=sequential,
    )
    rel = lambda p: p.relative_to(ws.root).as_posix() if p.is_relative_to(ws.root) else str(p)  # noqa: E731
    payload = {"run_id": out.run_id, "decision": out.decision, "first_approval": out.first_approval,
               "signed_by": out.signed_by, "decision_path": rel(out.decision_path),
               "report_path": rel(out.report_path),
               "attempt": out.attempt.model_dump(mode="json") if out.attempt else None}
    verdict = out.decision + (f" ({FIRST_APPROVAL})" if out.first_approval else "")
    lines = [f"{out.run_id}: {verdict}"]
    for r in out.results:
        lines.append(f"  {r.gate:<14} {r.status.value:<8} {r.reason}".rstrip())
    if out.attempt is not None:
        earlier = ", ".join(f"{e.run_id} ({e.decision})" for e in out.attempt.earlier)
        lines.append(f"attempt:  {out.attempt.number} of the {out.attempt.allowed} allowed for "
                     f"{inputs.candidate.manifest.checkpoint_id}"
                     + (f"; earlier: {earlier}" if earlier else ""))
    lines += [f"report:   {rel(out.report_dir / 'report.html')}", f"decision: {rel(out.decision_path)}"
              + (f" (signed by {out.signed_by})" if out.signed_by else " (unsigned)")]
    emit(as_json, payload, "\n".join(lines))
    if key is None:
        warn(f"no signing key (--signing-key or ${SIGNING_KEY_ENV}): decision {out.run_id} is unsigned, "
             "and `gate check --trusted-keys` will refuse it")
    if out.decision != "promote":
        failed = [r for r in out.results if r.status.value == "fail"]
        raise GateFailed(
            "decision reject: "
            + (
                "; ".join(f"gate {r.gate} failed (owner: {r.owner})" for r in failed)
                or "; ".join(out.blocking)
                or "not every gate ran"
            )
        )


def efficacy_cmd(
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="Checkpoint id (or prefix) to perturb.")],
    episodes: Annotated[
        int | None,
        typer.Option("--episodes", help="Rollouts per arm for gates that roll out (as gate run --episodes)."),
    ] = None,
    gates: Annotated[
        Path | None, typer.Option("--gates", help="Gate file (default: gates/ladder.toml).")
    ] = None,
    reseeds: Annotated[
        int,
        typer.Option(
            "--reseeds",
            help="Also rerun the clean checkpoint this many times "
            "with every gate's seed moved: the false-reject rate.",
        ),
    ] = 0,
    paired: Annotated[
        bool,
        typer.Option(
            "--paired",
            help="Run each perturbation with the clean checkpoint as "
            "its baseline, so change bounds are tested too.",
        ),
    ] = False,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    ray_address: RayAddressOpt = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Run the whole gate file (as --keep-going) on the checkpoint and on perturbations of it applied at
    inference; print and write (reports/<efficacy_id>/) which gate rejected each, on which threshold."""
    ws = workspace(store)
    parallel = parallel_from(workers, executor, ray_address)
    inputs = runner.load_inputs(ws, checkpoint, None, gates)

    def said(arm: Arm) -> None:
        typer.echo(f"efficacy: {arm.name}: {', '.join(arm.caught_by) or 'passes every gate'} "
                   f"({arm.wall_s:.0f} s)", err=True)

    out = measure(
        inputs,
        episodes=episodes,
        reseeds=reseeds,
        paired=paired,
        progress=progress_bars(),
        on_arm=said,
        parallel=parallel,
    )
    record = out.record()
    report = out.report_dir.relative_to(ws.root).as_posix() if out.report_dir.is_relative_to(ws.root) \
        else str(out.report_dir)
    emit(as_json, {**record, "report_path": f"{report}/efficacy.json"},
         f"{render_text(record)}\nreport: {report}/efficacy.md")


def register(app: typer.Typer) -> None:
    app.command("run")(run_cmd)
    app.command("efficacy")(efficacy_cmd)
