"""`ilgate dagger`: DAgger / HIL correction rounds in simulation, a few lines over ilgate.dagger."""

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
from ilgate.dagger import make_options, run_dagger


def dagger(
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="Checkpoint to start from (id or prefix).")],
    rounds: Annotated[int, typer.Option("--rounds", help="Correction rounds.")],
    episodes: Annotated[
        int, typer.Option("--episodes", help="Rollouts per round (the expert labels every state).")
    ],
    beta: Annotated[
        float,
        typer.Option(
            "--beta", help="Fraction of ticks the expert's action is executed (DAgger's mixture), in [0, 1]."
        ),
    ] = 0.0,
    finetune: Annotated[
        bool,
        typer.Option(
            "--finetune", help="Continue from the previous weights instead of retraining from scratch."
        ),
    ] = False,
    gates: Annotated[
        Path | None, typer.Option("--gates", help="Gate file (default: gates/ladder.toml).")
    ] = None,
    gate_episodes: Annotated[
        int | None, typer.Option("--gate-episodes", min=1, help="Rollouts per arm for gates that roll out.")
    ] = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    ray_address: RayAddressOpt = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Roll the policy out, let the scripted expert label (and take over), aggregate, retrain, gate."""
    options = make_options(rounds, episodes, beta, finetune=finetune, gate_episodes=gate_episodes)
    parallel = parallel_from(workers, executor, ray_address)
    out = run_dagger(workspace(store), checkpoint, options, gate_file=gates, progress=show_progress(),
                     gate_progress=progress_bars(), parallel=parallel)
    lines = []
    for r in out.rounds:
        sr = "—" if r.success_rate is None else f"{r.success_rate:.2f} (ci_low {r.ci_low:.2f})"
        gain = "" if r.gain is None else f", paired gain {r.gain.gain:+.2f} over the previous checkpoint"
        lines.append(f"round {r.round}: {r.release_id} (parent {r.parent_release_id}) -> {r.checkpoint_id}, "
                     f"{r.run_id}: {r.decision}; success {sr}{gain}; rollouts assisted "
                     f"{r.rollout_success_assisted:.2f}; signals: {'; '.join(r.signals.reasons) or 'none'}")
    if out.stopped_early:
        lines.append(out.stopped_early)
    lines.append(f"report: {out.report_path}")
    emit(as_json, out.payload(), "\n".join(lines))


def register(app: typer.Typer) -> None:
    app.command("dagger")(dagger)
