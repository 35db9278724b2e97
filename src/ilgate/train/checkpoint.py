"""Writing a checkpoint folder with its manifest, and loading one back — verified, never unpickled.

Layout: ``ws.checkpoint_dir(id)/`` holds the policy as its family saves it (for the ACT rungs
lerobot's `save_pretrained`: config.json, model.safetensors, policy_pre/postprocessor JSON and
one safetensors file per stateful step); ``manifests/checkpoints/<id>.json`` is the manifest.
Loading checks the manifest's own digest and every file's sha256 before any byte is parsed.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ilgate.errors import IntegrityError, NotFoundError
from ilgate.fsio import atomic_write_json
from ilgate.hashing import digest, file_sha256, short_id
from ilgate.policies.base import InferencePolicy, TrainablePolicy
from ilgate.release.manifest import FileEntry
from ilgate.train.manifest import CheckpointManifest, seal
from ilgate.workspace import Workspace


def folder_files(folder: Path) -> list[FileEntry]:
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    return [FileEntry(path=p.relative_to(folder).as_posix(), sha256=file_sha256(p), size=p.stat().st_size)
            for p in files]


def verify_folder(folder: Path, files: list[FileEntry], checkpoint_id: str) -> None:
    """IntegrityError naming the first file that is missing, altered or not in the manifest."""
    if not folder.is_dir():
        raise IntegrityError(f"checkpoint {checkpoint_id}: folder {folder} is missing")
    listed = {f.path for f in files}
    extra = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                   if p.is_file() and p.relative_to(folder).as_posix() not in listed)
    if extra:
        raise IntegrityError(f"checkpoint {checkpoint_id}: file {extra[0]} is not in its manifest")
    for entry in files:
        path = folder / entry.path
        if not path.is_file():
            raise IntegrityError(f"checkpoint {checkpoint_id}: file {entry.path} is missing")
        if path.stat().st_size != entry.size or file_sha256(path) != entry.sha256:
            raise IntegrityError(f"checkpoint {checkpoint_id}: file {entry.path} does not match its sha256 "
                                 "in the manifest (altered or corrupt)")


def write_checkpoint(ws: Workspace, policy: TrainablePolicy, fields: dict[str, Any]) -> CheckpointManifest:
    """Save ``policy``, hash its files into the manifest, and move both into place atomically."""
    staging = ws.scratch() / f"ckpt-staging-{uuid.uuid4().hex}"
    try:
        policy.save(staging)
        manifest = seal({**fields, "files": folder_files(staging)})
        dest = ws.checkpoint_dir(manifest.checkpoint_id)
        if dest.exists():
            # Same id = same content: an earlier identical run already put it there.
            verify_folder(dest, manifest.files, manifest.checkpoint_id)
        else:
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(staging, dest)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    path = ws.manifest_path("checkpoints", manifest.checkpoint_id)
    if not path.exists():  # the first run's measurements stay; a repeat adds no information to the id
        atomic_write_json(path, manifest.model_dump(mode="json"))
    return read_manifest(ws, manifest.checkpoint_id)


def read_manifest(ws: Workspace, checkpoint_id: str) -> CheckpointManifest:
    """The manifest for an id (or unambiguous prefix), its own digest verified."""
    path, manifest = ws.read_manifest("checkpoints", checkpoint_id, CheckpointManifest, "checkpoint_id")
    content = digest(manifest.hashed_content())
    if content != manifest.content_digest or short_id("ckpt", content) != manifest.checkpoint_id:
        raise IntegrityError(f"checkpoint manifest {path.name} was altered: its content no longer hashes "
                             f"to {manifest.checkpoint_id}")
    return manifest


class LoadedPolicy:
    """A verified checkpoint, ready to act. Observations: raw units, keyed by release feature names."""

    def __init__(self, manifest: CheckpointManifest, folder: Path, policy: InferencePolicy):
        self.manifest, self.folder, self.policy = manifest, folder, policy

    def reset(self) -> None:
        """Clear queues / aggregation / history at an episode start."""
        self.policy.reset()

    def predict_chunk(self, history: list[dict[str, np.ndarray]]) -> np.ndarray:
        """(K, A) raw actions from the observations so far (oldest first)."""
        return self.policy.predict_chunk(history)

    def select_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """(A,) the next action, from the checkpoint's own queue or temporal aggregation."""
        return self.policy.select_action(obs)

    def __repr__(self) -> str:
        m = self.manifest
        return f"LoadedPolicy({m.checkpoint_id}, stage={m.stage}, K={m.chunk_size}, H_e={m.n_action_steps})"


INFERENCE_THREADS = 1


def load_checkpoint(ws: Workspace, checkpoint_id: str) -> LoadedPolicy:
    """Verify every file against the manifest, then load with safetensors (no pickle anywhere)."""
    from ilgate.policies import REGISTRY

    manifest = read_manifest(ws, checkpoint_id)
    folder = ws.checkpoint_dir(manifest.checkpoint_id)
    verify_folder(folder, manifest.files, manifest.checkpoint_id)
    if manifest.stage not in REGISTRY:
        raise NotFoundError(f"checkpoint {manifest.checkpoint_id} is a {manifest.stage!r} policy, "
                            f"which this ilgate does not know ({', '.join(REGISTRY)})")
    layout = manifest.features.layout(fps=int(manifest.controller_rate_hz))
    # One inference thread: these networks are small, a closed loop calls them once per tick,
    # and two OpenMP threads on a busy 2-core machine spin against each other (measured here:
    # the offline gate took 34 s with torch's default threads, 1.2 s with one).
    torch.set_num_threads(INFERENCE_THREADS)
    return LoadedPolicy(manifest, folder, REGISTRY[manifest.stage].load(folder, layout))
