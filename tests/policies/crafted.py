"""Re-sealing a checkpoint: an attacker with write access edits its folder, then recomputes every
file's sha256 and the id, so every integrity check passes and only what the files *say* is left
to refuse."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from ilgate.fsio import atomic_write_json
from ilgate.policies.checkpoint import CheckpointManifest, folder_files, seal
from ilgate.workspace import Workspace


def reseal(ws: Workspace, checkpoint_id: str, edit: Callable[[Path], None]) -> str:
    """A copy of ``checkpoint_id`` with ``edit(folder)`` applied, sealed under its new id."""
    manifest = CheckpointManifest.model_validate(
        json.loads(ws.manifest_path("checkpoints", checkpoint_id).read_text()))
    folder = ws.scratch() / f"reseal-{checkpoint_id}"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(ws.checkpoint_dir(checkpoint_id), folder)
    for path in folder.rglob("*"):
        os.chmod(path, 0o755 if path.is_dir() else 0o644)
    edit(folder)
    fields = manifest.model_dump(mode="json", exclude={"checkpoint_id", "content_digest"})
    forged = seal({**fields, "files": [f.model_dump() for f in folder_files(folder)]})
    dest = ws.checkpoint_dir(forged.checkpoint_id)
    shutil.rmtree(dest, ignore_errors=True)
    shutil.move(folder, dest)
    atomic_write_json(ws.manifest_path("checkpoints", forged.checkpoint_id), forged.model_dump(mode="json"))
    return forged.checkpoint_id


def edit_json(name: str, change: Callable[[dict], object]) -> Callable[[Path], None]:
    """An edit that changes the JSON document ``name`` in place (``change``'s return is ignored)."""
    def edit(folder: Path) -> None:
        doc = json.loads((folder / name).read_text())
        change(doc)
        (folder / name).write_text(json.dumps(doc))
    return edit


def write(name: str, data: bytes | Callable[[bytes], bytes]) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        path = folder / name
        path.write_bytes(data(path.read_bytes()) if callable(data) else data)
    return edit
