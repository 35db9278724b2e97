"""`ilgate study window`: seed 000's window study over a release (ilgate.study)."""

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
    workspace,
)
from ilgate.study import PRESETS, parse_ints, parse_names, run_window_study
from ilgate.study import STAGES as STUDY_STAGES


def window_cmd(
    release: Annotated[str, typer.Option("--release", help="Release id (or prefix).")],
    windows: Annotated[
        str, typer.Option("--windows", help="Observation windows W, comma-separated.")
    ] = "1,8,32,64",
    stages: Annotated[str, typer.Option("--stages", help="Models, comma-separated.")] = ",".join(
        STUDY_STAGES
    ),
    preset: Annotated[
        str,
        typer.Option("--preset", help="Training preset(s), comma-separated: " + " | ".join(PRESETS) + "."),
    ] = "ilgate",
    processor: Annotated[
        str | None, typer.Option("--processor", help="Processor (default: the release's).")
    ] = None,
    steps: Annotated[
        int | None,
        typer.Option(
            "--steps",
            help="Optimizer steps per cell: replaces the ilgate preset's 600, caps seed000's 100 epochs.",
        ),
    ] = None,
    seeds: Annotated[
        str, typer.Option("--seeds", help="Training seeds per cell, comma-separated.")
    ] = "0,1,2",
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", help="Frames per step (default: the preset's).")
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option(
            "--episodes",
            help="Closed-loop rollouts per cell and seed (default: the gate file's; 0: offline only).",
        ),
    ] = None,
    horizon: Annotated[
        int | None,
        typer.Option("--horizon", help="Max control steps per rollout (default: the gate file's)."),
    ] = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    ray_address: RayAddressOpt = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Test action MSE per window and model (seed 000 Table 2), raw and per dimension, and
    closed-loop success."""
    ws = workspace(store)
    rel_id = ws.resolve_manifest("datasets", release).stem
    proc_id = ws.resolve_manifest("processors", processor).stem if processor else None
    out = run_window_study(
        ws,
        rel_id,
        parse_ints(windows, "--windows"),
        parse_names(stages),
        processor_id=proc_id,
        presets=parse_names(preset),
        steps=steps,
        seeds=parse_ints(seeds, "--seeds"),
        batch_size=batch_size,
        episodes=episodes,
        horizon=horizon,
        progress=progress_bars(),
        parallel=parallel_from(workers, executor, ray_address),
    )
    text = (Path(out["path"]) / "study.md").read_text()
    emit(
        as_json,
        {k: out[k] for k in ("study_id", "path", "columns", "table", "release_id", "processor_id")},
        text,
    )


def register(app: typer.Typer) -> None:
    app.command("window")(window_cmd)
