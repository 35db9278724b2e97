"""What a report depends on, as file references and digests.

Every path is stored relative to the workspace root when it lies inside it (so a workspace
can be moved or cloned), else absolute. ``gate check`` resolves them the same way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ilgate.hashing import file_sha256
from ilgate.provenance import code_commit, code_digest


def rel_path(root: Path, path: Path) -> str:
    path = Path(path).resolve()
    try:
        return path.relative_to(Path(root).resolve()).as_posix()
    except ValueError:
        return path.as_posix()


def resolve(root: Path, stored: str) -> Path:
    p = Path(stored)
    return p if p.is_absolute() else Path(root) / p


def file_ref(root: Path, path: Path) -> dict[str, str]:
    return {"path": rel_path(root, path), "sha256": file_sha256(path)}


def tree_refs(root: Path, folder: Path) -> list[dict[str, str]]:
    """Every file under ``folder`` (sorted), e.g. a checkpoint's saved policy."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return [file_ref(root, p) for p in sorted(folder.rglob("*")) if p.is_file()]


def code_identity() -> dict[str, Any]:
    """The evaluating code: git commit, dirty flag and a digest of ilgate's sources (which pins
    the code even in a dirty tree). The same definitions a checkpoint manifest records, computed
    once per process."""
    commit, dirty = code_commit()
    return {"commit": commit, "dirty": dirty, "source_digest": code_digest()}
