"""`ilgate ladder run` (`ladder status` is in ladder_status.py, `study window` in study.py: each
imports only what it runs)."""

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
    show_progress,
    workspace,
)
from ilgate.gates import GATES
from ilgate.gates.config import load_gate_file
from ilgate.gates.sizing import sizing_warnings
from ilgate.ladder import DEFAULT_DAGGER_EPISODES, DEFAULT_SEEDS, DEFAULT_STAGES, parse_rung, run_ladder
from ilgate.ladder.presets import check_task, ladder_preset, resolve_settings
from ilgate.release.freeze import load_release
from ilgate.signing import SIGNING_KEY_ENV, load_signing_key


def run_cmd(
    release: Annotated[str, typer.Option("--release", help="Release id (or prefix).")],
    processor: Annotated[str, typer.Option("--processor", help="Processor id (or prefix).")],
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            help="A full-size run: lift | square (seeds, stages, "
            "steps, batch size, episodes; explicit options override).",
        ),
    ] = None,
    seeds: Annotated[
        int | None, typer.Option("--seeds", help=f"Training seeds per rung (default {DEFAULT_SEEDS}).")
    ] = None,
    stages: Annotated[
        str | None,
        typer.Option(
            "--stages",
            help="Rungs, lowest first (default "
            + ",".join(DEFAULT_STAGES)
            + "); STAGE+dagger or STAGE+daggerR: "
            "that stage after R DAgger rounds.",
        ),
    ] = None,
    steps: Annotated[
        int | None, typer.Option("--steps", help="Optimizer steps per rung (the same budget).")
    ] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", help="Frames per step, every rung.")
    ] = None,
    episodes: Annotated[
        int | None, typer.Option("--episodes", help="Rollouts per arm in gates that roll out.")
    ] = None,
    dagger_episodes: Annotated[
        int | None,
        typer.Option(
            "--dagger-episodes",
            help=f"Rollouts per DAgger round of a STAGE+dagger rung (default {DEFAULT_DAGGER_EPISODES}).",
        ),
    ] = None,
    adopted: Annotated[
        str | None,
        typer.Option("--adopted", help="Adopted checkpoint ids (ilgate adopt), comma-separated: each a rung "
                                       "above the trained ones, named by its --stage."),
    ] = None,
    gates: Annotated[
        Path | None, typer.Option("--gates", help="Gate file (default: gates/ladder.toml).")
    ] = None,
    keep_going: Annotated[
        bool, typer.Option("--keep-going", help="Run every gate on every checkpoint.")
    ] = False,
    signing_key: Annotated[
        Path | None,
        typer.Option(
            "--signing-key",
            help=f"Ed25519 private key that signs every decision and ledger entry "
            f"(default: ${SIGNING_KEY_ENV}).",
        ),
    ] = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    ray_address: RayAddressOpt = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Train every rung under N seeds, gate each, promote a rung only for an independent gain;
    exit 3 if none."""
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
    ladder_file = load_gate_file(gates or ws.gate_file)
    # Each rung's own run shares the level among the rungs offered a first approval.
    for line in sizing_warnings(ladder_file, ladder_file.gates, GATES, settings.episodes,
                                share=len(settings.stages)):
        typer.echo(f"Warning: {line}", err=True)
    out = run_ladder(ws, rel_id, proc_id, stages=list(settings.stages), seeds=settings.seeds,
                     steps=settings.steps, batch_size=settings.batch_size, episodes=settings.episodes,
                     gate_file=gates, keep_going=keep_going, progress=show_progress(),
                     gate_progress=progress_bars(), signing_key=key, parallel=parallel,
                     dagger_episodes=settings.dagger_episodes,
                     adopted=[a.strip() for a in adopted.split(",") if a.strip()] if adopted else ())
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


def register(app: typer.Typer) -> None:
    app.command("run")(run_cmd)
