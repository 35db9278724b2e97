"""`ilgate ladder status|run` and `ilgate study window`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilgate.cli.common import (
    ExecutorOpt, JsonOpt, RayAddressOpt, StoreOpt, WorkersOpt, emit, parallel_from, progress_bars, show_progress,
    workspace,
)
from ilgate.decision import FIRST_APPROVAL
from ilgate.errors import IntegrityError
from ilgate.gates import GATES
from ilgate.gates.config import load_gate_file
from ilgate.gates.sizing import too_few_episodes
from ilgate.ladder import DEFAULT_DAGGER_EPISODES, DEFAULT_SEEDS, DEFAULT_STAGES, parse_rung, run_ladder
from ilgate.ladder.presets import check_task, ladder_preset, resolve_settings
from ilgate.release.freeze import load_release
from ilgate.ledger import Ledger, verify_signatures
from ilgate.signing import SIGNING_KEY_ENV, load_signing_key, load_trusted_keys
from ilgate.study import PRESETS, parse_ints, parse_names, run_window_study
from ilgate.study import STAGES as STUDY_STAGES

ladder_app = typer.Typer(help="The promotion ladder: run it, and see what is approved.", no_args_is_help=True)
study_app = typer.Typer(help="Studies over a release (seed 000's window study).", no_args_is_help=True)


@ladder_app.command("status")
def status_cmd(
    trusted_keys: Annotated[Path | None, typer.Option(
        "--trusted-keys", help="Also verify every signed entry against these public keys.")] = None,
    as_json: JsonOpt = False, store: StoreOpt = None,
) -> None:
    """Approved checkpoint per rung (stage), the rollback chain and the head digest; verifies the chain."""
    ledger = Ledger(workspace(store).ledger)
    status = ledger.status()
    if trusted_keys is not None:
        problems = verify_signatures(ledger.read()[0], load_trusted_keys(trusted_keys))
        if problems:
            raise IntegrityError("; ".join(problems))
    signed = f"{status['signed']} signed" + (" and verified" if trusted_keys is not None else "")
    lines = [f"ledger: {status['entries']} entries ({signed}, {status['unsigned']} unsigned), chain intact",
             f"head: {status['head']}"]
    if not status["ladders"]:
        lines.append("no approved checkpoints yet")
    for lad in status["ladders"]:
        lines.append(f"ladder {lad['ladder']} / task {lad['task']}")
        for stage, rung in lad["rungs"].items():
            notes = [f"run {rung['run_id']}"] + ([FIRST_APPROVAL] if rung["first_approval"] else []) \
                + [f"signed by {rung['signed_by']}" if rung["signed_by"] else "unsigned"]
            lines.append(f"  {stage:<16} {rung['checkpoint_id']}  ({', '.join(notes)})")
        lines.append("  rollback chain: " + " -> ".join(lad["chain"]))
    emit(as_json, status, "\n".join(lines))
    if status["torn_tail"]:
        typer.echo(f"Warning: {status['torn_tail']}; the next promotion sets it aside", err=True)


@ladder_app.command("run")
def run_cmd(
    release: Annotated[str, typer.Option("--release", help="Release id (or prefix).")],
    processor: Annotated[str, typer.Option("--processor", help="Processor id (or prefix).")],
    preset: Annotated[str | None, typer.Option("--preset", help="A full-size run: lift | square (seeds, stages, "
                                               "steps, batch size, episodes; explicit options override).")] = None,
    seeds: Annotated[int | None, typer.Option("--seeds", help=f"Training seeds per rung (default "
                                                               f"{DEFAULT_SEEDS}).")] = None,
    stages: Annotated[str | None, typer.Option("--stages", help="Rungs, lowest first (default "
                                               + ",".join(DEFAULT_STAGES) + "); STAGE+dagger or STAGE+daggerR: "
                                               "that stage after R DAgger rounds.")] = None,
    steps: Annotated[int | None, typer.Option("--steps", help="Optimizer steps per rung (the same budget).")] = None,
    batch_size: Annotated[int | None, typer.Option("--batch-size", help="Frames per step, every rung.")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", help="Rollouts per arm in gates that roll out.")] = None,
    dagger_episodes: Annotated[int | None, typer.Option(
        "--dagger-episodes", help=f"Rollouts per DAgger round of a STAGE+dagger rung (default "
                                  f"{DEFAULT_DAGGER_EPISODES}).")] = None,
    gates: Annotated[Path | None, typer.Option("--gates", help="Gate file (default: gates/ladder.toml).")] = None,
    keep_going: Annotated[bool, typer.Option("--keep-going", help="Run every gate on every checkpoint.")] = False,
    signing_key: Annotated[Path | None, typer.Option(
        "--signing-key", help=f"Ed25519 private key that signs every decision and ledger entry "
                              f"(default: ${SIGNING_KEY_ENV}).")] = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    ray_address: RayAddressOpt = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Train every rung under N seeds, gate each, promote a rung only for an independent gain; exit 3 if none."""
    key = load_signing_key(signing_key)  # before hours of training: a bad key fails now
    chosen = ladder_preset(preset) if preset else None
    parallel = parallel_from(workers, executor, ray_address)
    ws = workspace(store)
    rel_id = ws.resolve_manifest("datasets", release).stem
    proc_id = ws.resolve_manifest("processors", processor).stem
    if preset:
        check_task(preset, rel_id, load_release(ws, rel_id)[0].task_card.task)
    rungs = [s.strip() for s in stages.split(",") if s.strip()] if stages else None
    settings = resolve_settings(chosen, stages=rungs, seeds=seeds, steps=steps, batch_size=batch_size,
                                episodes=episodes, dagger_episodes=dagger_episodes)
    for name in settings.stages:  # a misspelt rung is refused before any warning or training
        parse_rung(name)
    for line in too_few_episodes(load_gate_file(gates or ws.gate_file).gates, GATES, settings.episodes):
        typer.echo(f"Warning: {line}", err=True)
    out = run_ladder(ws, rel_id, proc_id, stages=list(settings.stages), seeds=settings.seeds,
                     steps=settings.steps, batch_size=settings.batch_size, episodes=settings.episodes,
                     gate_file=gates, keep_going=keep_going, progress=show_progress(),
                     gate_progress=progress_bars(), signing_key=key, parallel=parallel,
                     dagger_episodes=settings.dagger_episodes)
    lines = [f"{out.ladder_id}: approved rung {out.approved_stage or 'none'}", f"verdict: {out.verdict}"]
    lines += [f"  {r.stage:<16} {'promoted' if r.promoted else 'held':<9} {r.reason}" for r in out.rungs]
    lines += [f"ladder report: {out.report_path}"]
    if out.html_path:
        lines += [f"gate report:   {out.html_path}", f"decision:      {out.decision_path}"]
    emit(as_json, out.model_dump(mode="json"), "\n".join(lines))
    if out.approved_stage is None:
        # Not an error: the ladder ran and its verdict line (printed above) names the best rung
        # and the bound it missed.
        raise typer.Exit(3)


@study_app.command("window")
def window_cmd(
    release: Annotated[str, typer.Option("--release", help="Release id (or prefix).")],
    windows: Annotated[str, typer.Option("--windows", help="Observation windows W, comma-separated.")] = "1,8,32,64",
    stages: Annotated[str, typer.Option("--stages", help="Models, comma-separated.")] = ",".join(STUDY_STAGES),
    preset: Annotated[str, typer.Option("--preset", help="Training preset(s), comma-separated: "
                                                         + " | ".join(PRESETS) + ".")] = "ilgate",
    processor: Annotated[str | None, typer.Option("--processor", help="Processor (default: the release's).")] = None,
    steps: Annotated[int | None, typer.Option("--steps", help="Optimizer steps per cell: replaces the ilgate "
                                                              "preset's 600, caps seed000's 100 epochs.")] = None,
    seeds: Annotated[str, typer.Option("--seeds", help="Training seeds per cell, comma-separated.")] = "0,1,2",
    batch_size: Annotated[int | None, typer.Option("--batch-size", help="Frames per step (default: the preset's).")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", help="Closed-loop rollouts per cell and seed "
                                                                    "(default: the gate file's; 0: offline only).")] = None,
    horizon: Annotated[int | None, typer.Option("--horizon", help="Max control steps per rollout (default: the gate file's).")] = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    ray_address: RayAddressOpt = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Test action MSE per window and model (seed 000 Table 2), raw and per dimension, and closed-loop success."""
    ws = workspace(store)
    rel_id = ws.resolve_manifest("datasets", release).stem
    proc_id = ws.resolve_manifest("processors", processor).stem if processor else None
    out = run_window_study(ws, rel_id, parse_ints(windows, "--windows"), parse_names(stages), processor_id=proc_id,
                           presets=parse_names(preset), steps=steps, seeds=parse_ints(seeds, "--seeds"),
                           batch_size=batch_size, episodes=episodes, horizon=horizon, progress=progress_bars(),
                           parallel=parallel_from(workers, executor, ray_address))
    text = (Path(out["path"]) / "study.md").read_text()
    emit(as_json, {k: out[k] for k in ("study_id", "path", "columns", "table", "release_id", "processor_id")}, text)


def register(app: typer.Typer) -> None:
    app.add_typer(ladder_app, name="ladder")
    app.add_typer(study_app, name="study")
