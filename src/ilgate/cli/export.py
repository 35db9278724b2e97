"""``ilgate export``: what ilgate holds, in the formats other tools read."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilgate.cli.common import JsonOpt, StoreOpt, emit, workspace
from ilgate.release.export import export_train_split


def train_split_cmd(
    release: Annotated[str, typer.Argument(help="Release id (or prefix).", show_default=False)],
    out: Annotated[Path, typer.Option("--out", help="New dataset folder (must not exist or be empty).",
                                      show_default=False)],
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Write a release's train episodes as a LeRobotDataset v3 (lerobot-train's input: the test split never
    seen, train-only meta/stats.json), with its lineage."""
    ws = workspace(store)
    lineage = export_train_split(ws, release, out)
    emit(as_json, lineage, f"{lineage['out']}: {len(lineage['episodes'])} train episode(s), "
                           f"{lineage['frames']} frames of release {lineage['release_id']} (lineage in "
                           f"meta/ilgate_lineage.json; `lerobot-train --dataset.root={lineage['out']}`)")


def register(app: typer.Typer) -> None:
    app.command("train-split")(train_split_cmd)
