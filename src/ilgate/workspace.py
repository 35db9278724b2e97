"""The workspace: like git, every command finds it by walking up from the current folder.

A workspace is a folder holding ``manifests/`` and ``gates/`` (made by ``ilgate init``).
Its content-addressed store defaults to ``<root>/.ilgate`` and can be moved with
``--store`` or ``ILGATE_STORE``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TypeVar

from ilgate.errors import IntegrityError, NotFoundError, WorkspaceError
from ilgate.fsio import atomic_write_text, loads_json

M = TypeVar("M")
STORE_ENV = "ILGATE_STORE"
DEFAULT_STORE = ".ilgate"
DEFAULT_GATE_FILE = "gates/ladder.toml"
MANIFEST_KINDS = ("datasets", "processors", "checkpoints")
# An id, or a prefix of one, as a user may type it: checked before it becomes part of a path or a
# glob, so `../../elsewhere/rel-…`, `/etc/passwd` or `rel-*` never reach the file system.
ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,79}")
ID_PREFIXES = {"datasets": "rel", "processors": "proc", "checkpoints": "ckpt"}


def check_id(kind: str, ident: str) -> str:
    """``ident`` unchanged, or NotFoundError when it cannot be an id (or id prefix) of ``kind``."""
    if not isinstance(ident, str) or not ID_PATTERN.fullmatch(ident):
        raise NotFoundError(f"{str(ident)[:100]!r} is not a {kind.rstrip('s')} id or id prefix "
                            f"(like {ID_PREFIXES.get(kind, 'id')}-1f2e…: letters, digits, '-' and '_' only)")
    return ident


@dataclass(frozen=True)
class Workspace:
    root: Path
    store: Path

    # ---- where things live -------------------------------------------------------------
    @property
    def manifests(self) -> Path:
        return self.root / "manifests"

    @property
    def reports(self) -> Path:
        return self.root / "reports"

    @property
    def gate_file(self) -> Path:
        return self.root / DEFAULT_GATE_FILE

    @property
    def ledger(self) -> Path:
        return self.manifests / "ledger.jsonl"

    @property
    def attempts(self) -> Path:
        """The attempt log: every recorded gate run, rejects included (ilgate.attempts)."""
        return self.manifests / "attempts.jsonl"

    def manifest_path(self, kind: str, ident: str) -> Path:
        if kind not in MANIFEST_KINDS:
            raise ValueError(f"unknown manifest kind {kind!r}")
        return self.manifests / kind / f"{check_id(kind, ident)}.json"

    def objects(self) -> Path:
        """Content-addressed blobs: ``objects/<sha[:2]>/<sha>``."""
        return self.store / "objects"

    def release_dir(self, release_id: str) -> Path:
        """The release's files as a LeRobotDataset tree (hard links into ``objects``)."""
        return self.store / "releases" / check_id("datasets", release_id)

    def checkpoint_dir(self, checkpoint_id: str) -> Path:
        return self.store / "checkpoints" / check_id("checkpoints", checkpoint_id)

    def scratch(self) -> Path:
        """Work in progress (staging, resumable training state); never referenced by a hash."""
        path = self.store / "tmp"
        path.mkdir(parents=True, exist_ok=True)
        return path

    def resolve_manifest(self, kind: str, ident: str) -> Path:
        """The manifest for ``ident`` (a full id or an unambiguous prefix of one)."""
        path = self.manifest_path(kind, ident)
        if path.is_file():
            return path
        folder = self.manifests / kind
        hits = sorted(folder.glob(f"{ident}*.json")) if folder.is_dir() else []
        if len(hits) == 1:
            return hits[0]
        noun = kind.rstrip("s")
        if not hits:
            raise NotFoundError(f"no {noun} {ident!r} in {folder}")
        raise NotFoundError(f"{noun} prefix {ident!r} is ambiguous: "
                            + ", ".join(h.stem for h in hits))

    def manifest_ids(self, kind: str) -> list[str]:
        """Every stored id of ``kind``, sorted; parse each with :meth:`read_manifest`."""
        if kind not in MANIFEST_KINDS:
            raise ValueError(f"unknown manifest kind {kind!r}")
        folder = self.manifests / kind
        return sorted(p.stem for p in folder.glob("*.json")) if folder.is_dir() else []

    def read_manifest(self, kind: str, ident: str, model: type[M], id_field: str) -> tuple[Path, M]:
        """Parse the manifest for ``ident`` into ``model``; refuse one whose id is not its file name.

        Each kind's own integrity rules (digests, golden batches) are checked by its loader.
        """
        path = self.resolve_manifest(kind, ident)
        try:
            manifest = model.model_validate(loads_json(path.read_bytes()))
        except (OSError, ValueError) as exc:  # JSON and pydantic validation errors are ValueErrors
            raise IntegrityError(f"{path}: not a readable {kind.rstrip('s')} manifest: "
                                 f"{' '.join(str(exc).split())[:300]}") from exc
        if getattr(manifest, id_field) != path.stem:
            raise IntegrityError(
                f"{path}: holds {kind.rstrip('s')} {getattr(manifest, id_field)}, not {path.stem}"
            )
        return path, manifest


def _store_for(root: Path, store: str | os.PathLike | None) -> Path:
    chosen = store or os.environ.get(STORE_ENV) or DEFAULT_STORE
    path = Path(chosen)
    return (path if path.is_absolute() else root / path).resolve()


def find_workspace(start: Path | None = None, store: str | os.PathLike | None = None) -> Workspace:
    here = Path(start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / "manifests").is_dir() and (folder / "gates").is_dir():
            return Workspace(root=folder, store=_store_for(folder, store))
    raise WorkspaceError(f"not inside an ilgate workspace (searched up from {here}); "
                         "run `ilgate init` first")


# The default gate files: robosuite tasks (closed loop in simulation) and robots with no simulator.
GATE_FILES = {False: "data/ladder.toml", True: "data/ladder_nosim.toml"}


def default_gate_text(no_sim: bool = False) -> str:
    return resources.files("ilgate").joinpath(GATE_FILES[no_sim]).read_text(encoding="utf-8")


def init_workspace(root: Path, store: str | os.PathLike | None = None, *, no_sim: bool = False) -> Workspace:
    """Make (or complete) a workspace at ``root``. ``no_sim``: its gate file is the no-simulator
    default; an existing gate file is replaced only when it is the other default, untouched (a
    WorkspaceError when it differs from the one asked for: it may hold someone's edits)."""
    root = Path(root).resolve()
    ws = Workspace(root=root, store=_store_for(root, store))
    wanted = default_gate_text(no_sim)
    write_gates = True
    if ws.gate_file.is_file():
        have = ws.gate_file.read_bytes().decode("utf-8", errors="replace")
        write_gates = no_sim and have == default_gate_text(False)  # the sim default becomes the no-sim one
        if no_sim and have not in (wanted, default_gate_text(False)):
            raise WorkspaceError(f"{ws.gate_file} exists and is not a default gate file; move it away to "
                                 "write the no-simulator one (nothing was changed)")
    for kind in MANIFEST_KINDS:
        (ws.manifests / kind).mkdir(parents=True, exist_ok=True)
    (root / "gates").mkdir(exist_ok=True)
    ws.reports.mkdir(exist_ok=True)
    ws.objects().mkdir(parents=True, exist_ok=True)
    if write_gates:
        atomic_write_text(ws.gate_file, wanted)
    ignore = root / ".gitignore"
    lines = ignore.read_text().splitlines() if ignore.exists() else []
    rel = os.path.relpath(ws.store, root)
    if not rel.startswith("..") and f"{rel}/" not in lines and rel not in lines:
        atomic_write_text(ignore, "\n".join([*lines, f"{rel}/"]) + "\n")
    return ws
