"""`ilgate gate run` and `ilgate gate check`: a few lines each over ilgate.gates / ilgate.report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilgate.cli.common import JsonOpt, StoreOpt, emit, progress_bars, workspace
from ilgate.errors import GateFailed, IlgateError, IntegrityError, UsageError
from ilgate.gates import GATES, runner
from ilgate.gates.sizing import plan, too_few_episodes
from ilgate.report.verify import check_decision, write_junit

gate_app = typer.Typer(help="Run the gate ladder on a checkpoint; check a decision.", no_args_is_help=True)


@gate_app.command("run")
def run_cmd(
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="Candidate checkpoint id (or prefix).")],
    baseline: Annotated[str | None, typer.Option("--baseline", help="Baseline checkpoint id; without one "
                                                 "change bounds are not evaluated (rubber stamp).")] = None,
    gates: Annotated[Path | None, typer.Option("--gates", help="Gate file (default: gates/ladder.toml).")] = None,
    only: Annotated[str | None, typer.Option("--only", help="Comma-separated gates to run; the others are "
                                             "recorded as not selected (the decision is then reject).")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", help="Rollouts per arm for gates that roll out.")] = None,
    keep_going: Annotated[bool, typer.Option("--keep-going", help="Run every gate even after a failure.")] = False,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Run the ladder's gates in order; write the report and decision; exit 3 on reject."""
    ws = workspace(store)
    names = [n.strip() for n in only.split(",") if n.strip()] if only else None
    if only is not None and not names:
        raise UsageError("--only needs at least one gate name")
    inputs = runner.load_inputs(ws, checkpoint, baseline, gates)
    for line in too_few_episodes(inputs.ladder.gates, GATES, episodes):
        typer.echo(f"Warning: {line}", err=True)
    out = runner.run_gates(inputs, only=names, episodes=episodes, keep_going=keep_going, progress=progress_bars())
    rel = lambda p: p.relative_to(ws.root).as_posix() if p.is_relative_to(ws.root) else str(p)  # noqa: E731
    payload = {"run_id": out.run_id, "decision": out.decision, "rubber_stamp": out.rubber_stamp,
               "decision_path": rel(out.decision_path), "report_path": rel(out.report_path)}
    lines = [f"{out.run_id}: {out.decision}" + (" (rubber stamp: no baseline)" if out.rubber_stamp else "")]
    for r in out.results:
        lines.append(f"  {r.gate:<14} {r.status.value:<8} {r.reason}".rstrip())
    lines += [f"report:   {rel(out.report_dir / 'report.html')}", f"decision: {rel(out.decision_path)}"]
    emit(as_json, payload, "\n".join(lines))
    if out.decision != "promote":
        failed = [r for r in out.results if r.status.value == "fail"]
        raise GateFailed(f"decision reject: " + ("; ".join(f"gate {r.gate} failed (owner: {r.owner})" for r in failed)
                                                 or "not every gate ran"))


@gate_app.command("check")
def check_cmd(
    decision: Annotated[Path, typer.Argument(help="A reports/<run_id>/decision.json.")],
    junit: Annotated[Path | None, typer.Option("--junit", help="Also write JUnit XML (one testcase per gate).")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Recompute every digest; exit 0 for an intact promote, 3 for an intact reject, 1 if altered."""
    result = check_decision(decision)
    if junit is not None:
        write_junit(junit, result)
    payload = {"decision_path": str(decision), "intact": result.intact, "decision": result.verdict,
               "problems": result.problems, "files_checked": result.files_checked}
    if result.problems:
        if as_json:
            emit(True, payload)
        raise IntegrityError("; ".join(result.problems))
    d = result.decision
    emit(as_json, payload, f"{d['run_id']}: intact ({result.files_checked} files verified), decision "
                           f"{d['decision']}" + (" (rubber stamp)" if d["rubber_stamp"] else ""))
    if d["decision"] != "promote":
        raise GateFailed(f"decision {d['run_id']} is reject: " + "; ".join(d["blocking"]))


@gate_app.command("plan")
def plan_cmd(
    target: Annotated[float, typer.Option("--target", help="The Wilson 95 % lower bound to show, e.g. the gate "
                                          "file's success_rate.ci_low bound.")],
    expect: Annotated[float, typer.Option("--expect", help="The policy's true success you expect.")],
    power: Annotated[float, typer.Option("--power", help="Chance the evaluation shows the bound.")] = 0.8,
    as_json: JsonOpt = False,
) -> None:
    """Smallest episodes for which a policy of true success EXPECT shows a Wilson lower bound >= TARGET."""
    for name, value in (("--target", target), ("--expect", expect), ("--power", power)):
        if not 0.0 < value < 1.0:
            raise IlgateError(f"{name} must be in (0, 1), got {value:g}")
    if expect <= target:
        raise IlgateError(f"--expect must exceed --target for the bound to be shown, got {expect:g} <= {target:g}")
    try:
        p = plan(target, expect, power)
    except ValueError as exc:
        raise IlgateError(str(exc)) from exc
    payload = {"episodes": p.episodes, "target": target, "expect": expect, "power": power,
               "successes_needed": p.successes_needed, "achieved_power": p.achieved_power}
    emit(as_json, payload, f"{p.episodes} episodes: a policy of true success {expect:g} shows a Wilson 95 % "
                           f"lower bound >= {target:g} (needs {p.successes_needed}/{p.episodes} successes) "
                           f"with probability {p.achieved_power:.3f} >= {power:g}")


def register(app: typer.Typer) -> None:
    app.add_typer(gate_app, name="gate")
