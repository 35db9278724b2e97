"""`ilgate steer`: a base checkpoint, a world model and a value model become one steered checkpoint."""

from __future__ import annotations

from typing import Annotated

import typer

from ilgate.cli.common import JsonOpt, StoreOpt, emit, workspace
from ilgate.errors import UsageError
from ilgate.train.steer import steer


def steer_cmd(
    checkpoint: Annotated[
        str, typer.Option("--checkpoint", help="The base policy's checkpoint id (or prefix).")
    ],
    world_model: Annotated[
        str, typer.Option("--world-model", help="A world_model checkpoint of the same release and processor.")
    ],
    value: Annotated[
        str, typer.Option("--value", help="A value checkpoint of the same release and processor.")
    ],
    candidates: Annotated[
        int, typer.Option("--candidates", help="K: chunks drawn from the base per decision (>= 1).")
    ] = 8,
    primitives: Annotated[
        str, typer.Option("--primitives", help="default: ±x/±y/±z translations and gripper open/close; none.")
    ] = "default",
    horizon: Annotated[
        int | None,
        typer.Option("--horizon", help="T: steps imagined per candidate (default: the base's chunk size)."),
    ] = None,
    noise_scale: Annotated[
        float | None,
        typer.Option(
            "--noise-scale",
            help="A base that cannot sample: its K-1 extra candidates are its chunk offset by "
            "this many train std (Gaussian, per motion dimension).",
        ),
    ] = None,
    primitive_scale: Annotated[
        float,
        typer.Option(
            "--primitive-scale", help="A translation primitive's step, in train std of its dimension."
        ),
    ] = 1.0,
    seed: Annotated[
        int, typer.Option("--seed", min=0, help="Seeds the draws (a rollout is a function of its seed).")
    ] = 0,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Wrap a checkpoint in deploy-time steering (seed 002): world model + value model pick each chunk."""
    if primitives not in ("default", "none"):
        raise UsageError(f"--primitives must be default or none, got {primitives!r}")
    ws = workspace(store)
    m = steer(
        ws,
        checkpoint,
        world_model,
        value,
        candidates=candidates,
        primitives=primitives,  # type: ignore[arg-type]
        horizon=horizon,
        noise_scale=noise_scale,
        primitive_scale=primitive_scale,
        seed=seed,
    )
    cfg = m.policy_config
    emit(
        as_json,
        {
            "checkpoint_id": m.checkpoint_id,
            "stage": m.stage,
            "base": cfg["base"]["checkpoint_id"],
            "world_model": cfg["world_model"]["checkpoint_id"],
            "value": cfg["value"]["checkpoint_id"],
            "candidates": cfg["candidates"],
            "sampler": cfg["sampler"],
            "primitives": [p["name"] for p in cfg["primitive_set"]],
            "horizon": cfg["horizon"],
            "path": str(ws.checkpoint_dir(m.checkpoint_id)),
        },
        text=m.checkpoint_id,
    )


def register(app: typer.Typer) -> None:
    app.command("steer")(steer_cmd)
