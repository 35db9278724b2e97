"""`ilgate train`: train one rung on a frozen release and print its checkpoint id."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilgate.cli.common import JsonOpt, StoreOpt, emit, workspace
from ilgate.errors import UsageError
from ilgate.policies import PARTS, REGISTRY, TRAINABLE
from ilgate.train.config import check_overrides, load_config_file
from ilgate.train.devices import DEVICES, launched_main, resolve_device
from ilgate.train.loop import train

STAGE_HELP = "Rung: " + ", ".join(REGISTRY) + "; or a steering part (ilgate steer): " + ", ".join(PARTS) + "."


def train_command(
    stage: Annotated[str, typer.Option("--stage", help=STAGE_HELP)],
    release: Annotated[str, typer.Option("--release", help="Release id (or unambiguous prefix).")],
    processor: Annotated[str, typer.Option("--processor", help="Processor id (or unambiguous prefix).")],
    seed: Annotated[int, typer.Option("--seed", help="Seed for initialisation, sampling and dropout.")] = 0,
    steps: Annotated[
        int | None, typer.Option("--steps", min=1, help="Optimizer steps (overrides the config).")
    ] = None,
    batch_size: Annotated[int | None, typer.Option("--batch-size", min=1, help="Frames per step.")] = None,
    label_fraction: Annotated[
        float | None,
        typer.Option("--label-fraction", help="intent: fraction of train episodes whose label the learner is "
                                              "given, in (0, 1] (default 0.1; overrides the config)."),
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="TOML/JSON with [policy] and [train] tables.")
    ] = None,
    device: Annotated[
        str | None,
        typer.Option(
            "--device",
            help="auto (cuda when torch sees a GPU), cpu or cuda; overrides [train] device. Several "
            "GPUs (or CPU processes): accelerate launch --multi_gpu --num_processes N -m ilgate train ...",
        ),
    ] = None,
    fresh: Annotated[
        bool, typer.Option("--fresh", help="Ignore saved state of an earlier identical run.")
    ] = False,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Progress bar on stderr.")
    ] = True,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Train a rung; resumes an interrupted identical run. Prints the checkpoint id."""
    if stage not in TRAINABLE:
        raise UsageError(f"--stage must be one of {', '.join(TRAINABLE)}, got {stage!r}")
    ws = workspace(store)
    overrides = load_config_file(config) if config is not None else check_overrides(None)
    if steps is not None:
        overrides["train"]["steps"] = steps
    if batch_size is not None:
        overrides["train"]["batch_size"] = batch_size
    if label_fraction is not None:
        if not TRAINABLE[stage].learns_from_labels:
            raise UsageError(f"--label-fraction is an option of stages that learn from labels (intent), "
                             f"not {stage}")
        overrides["policy"]["label_fraction"] = label_fraction
    if device is not None:
        if device not in DEVICES:
            raise UsageError(f"--device must be one of {', '.join(DEVICES)}, got {device!r}")
        overrides["train"]["device"] = resolve_device(device, source="--device")
    manifest = train(ws, stage, release, processor, overrides, seed=seed, progress=progress, resume=not fresh)
    if not launched_main():
        return  # one line per run, not one per data-parallel process
    emit(as_json, {"checkpoint_id": manifest.checkpoint_id, "stage": manifest.stage,
                   "release_id": manifest.release_id, "processor_id": manifest.processor_id,
                   "path": str(ws.checkpoint_dir(manifest.checkpoint_id))},
         text=manifest.checkpoint_id)


def register(app: typer.Typer) -> None:
    app.command("train")(train_command)
