"""What a report depends on, as file references and digests.

Every path is stored relative to the workspace root when it lies inside it (so a workspace
can be moved or cloned), else absolute. ``gate check`` resolves them the same way.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path
from typing import Any

import ilgate
from ilgate.hashing import digest, file_sha256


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


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def code_identity() -> dict[str, Any]:
    """The evaluating code: git commit, whether the package tree is dirty, and a digest of its
    sources (which pins the code even when the tree is dirty). Computed once per process."""
    package = Path(ilgate.__file__).resolve().parent
    sources = sorted(p for p in package.rglob("*") if p.is_file() and p.suffix in {".py", ".toml"})
    source_digest = digest({p.relative_to(package).as_posix(): file_sha256(p) for p in sources})
    commit = _git(["rev-parse", "HEAD"], package)
    status = _git(["status", "--porcelain", "--", "."], package) if commit else None
    return {"commit": commit or "unknown", "dirty": bool(status) if commit else None,
            "source_digest": source_digest}
