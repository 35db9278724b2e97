"""The content-addressed store: blobs at ``objects/<sha[:2]>/<sha>``, release trees of hard links.

A freeze stages everything under ``ws.scratch()`` and moves it into place only at the end;
on any error the staging folder is removed, so the store is left exactly as it was.

Durable in order: each blob's bytes are synced when staged, each rename into ``objects/`` and
the release tree's links are synced before the tree is published, and the tree before the
caller writes the manifest — so a manifest that survives a power loss never names a missing or
empty blob. Two freezes of the same data may commit at once: whichever publishes the tree
first wins, and the other finds it intact. A freeze killed outright (SIGKILL, power loss) leaves
its staging folder behind, never referenced by a manifest; the next freeze on the same machine
removes those whose process is gone.
"""

from __future__ import annotations

import errno
import itertools
import os
import secrets
import shutil
from pathlib import Path

from ilgate.fsio import fsync_dir, make_dirs, staging_dir, sweep_dead_stagings
from ilgate.hashing import file_sha256
from ilgate.release.manifest import FileEntry
from ilgate.workspace import Workspace

STAGING = "freeze"  # staging folders in the store's scratch: freeze-<host>-<pid>-<token>

BLOB_MODE = 0o444  # blobs are immutable; a release tree links to them


def blob_path(ws: Workspace, sha: str) -> Path:
    return ws.objects() / sha[:2] / sha


class Staging:
    """Stage blobs and a release tree; ``commit`` moves them in, leaving the context cleans up."""

    def __init__(self, ws: Workspace):
        self.ws = ws
        self._had_scratch = (ws.store / "tmp").exists()
        self._had_store = ws.store.exists()
        self._had_objects = ws.objects().exists()
        sweep_dead_stagings(ws.scratch(), STAGING)
        self.dir = staging_dir(ws.scratch(), STAGING, secrets.token_hex(4))
        self.blobs = self.dir / "objects"
        self.blobs.mkdir(parents=True)
        self.entries: dict[str, FileEntry] = {}
        self._names = itertools.count()  # unique temporary names; staging may run on several threads

    # ---- staging (the bytes are written and hashed by ilgate.release.blobs) -------------------
    def new_part(self) -> Path:
        """A fresh temporary path in the staging folder for a blob being written."""
        return self.blobs / f"{next(self._names)}.part"

    def record(self, rel: str, tmp: Path, sha: str, size: int) -> FileEntry:
        """Name a staged file, written and synced, by its digest (the same content twice: one blob)."""
        os.replace(tmp, self.blobs / sha)
        entry = FileEntry(path=rel, sha256=sha, size=size)
        self.entries[rel] = entry
        return entry

    # ---- commit ----------------------------------------------------------------------------
    def commit(self, release_id: str) -> Path:
        """Blobs into ``objects/``, then the tree into ``releases/<id>`` (replacing a damaged one)."""
        moved: set[Path] = set()
        for entry in self.entries.values():
            staged = self.blobs / entry.sha256
            if not staged.exists():
                continue
            target = blob_path(self.ws, entry.sha256)
            if target.exists() and _intact(target, entry):
                continue
            make_dirs(target.parent)
            os.chmod(staged, BLOB_MODE)
            os.replace(staged, target)  # atomic; a racing freeze of the same bytes renames the same content
            moved.add(target.parent)
        for folder in sorted(moved):
            fsync_dir(folder)
        tree = self.dir / "tree"
        for entry in self.entries.values():
            dest = tree / entry.path
            dest.parent.mkdir(parents=True, exist_ok=True)
            _link_or_copy(blob_path(self.ws, entry.sha256), dest)
        for here, _dirs, _names in os.walk(tree):
            fsync_dir(Path(here))
        return self._publish(tree, self.ws.release_dir(release_id))

    def _publish(self, tree: Path, final: Path) -> Path:
        """Rename ``tree`` to ``final`` unless an intact tree is already there. Race-free: rename(2)
        onto a non-empty folder fails (ENOTEMPTY/EEXIST) instead of replacing it, and then the
        winner's tree is checked like any earlier one."""
        files = list(self.entries.values())
        make_dirs(final.parent)
        for attempt in range(8):
            if final.exists():
                if not tree_problems(final, files):
                    return final  # frozen before (or just now, by a racing freeze) and intact
                try:
                    os.replace(final, self.dir / f"old-tree-{attempt}")  # damaged: set it aside
                except FileNotFoundError:
                    pass  # a racing freeze set it aside first
            try:
                os.replace(tree, final)
            except OSError as exc:
                if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
                continue  # another freeze published between the check and the rename: check it
            fsync_dir(final.parent)
            return final
        raise OSError(errno.EBUSY, f"{final}: kept changing while this freeze tried to publish it")

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, *exc) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)
        if not self._had_scratch:  # leave the store exactly as it was
            _rmdir_quiet(self.ws.store / "tmp")
        if not self._had_objects:
            _rmdir_quiet(self.ws.objects())
        if not self._had_store:
            _rmdir_quiet(self.ws.store)


def _rmdir_quiet(path: Path) -> None:
    try:
        path.rmdir()
    except OSError:
        pass


def _intact(path: Path, entry: FileEntry) -> bool:
    return path.stat().st_size == entry.size and file_sha256(path) == entry.sha256


def _link_or_copy(src: Path, dest: Path) -> None:
    try:
        os.link(src, dest)
    except OSError:  # another filesystem, or one without hard links
        shutil.copyfile(src, dest)
        os.chmod(dest, BLOB_MODE)


def tree_problems(root: Path, files: list[FileEntry]) -> list[str]:
    """'changed: …', 'missing: …', 'extra: …' for a release tree against its file list."""
    if not root.is_dir():
        return [f"missing: the release folder {root}"]
    problems = []
    expected = {f.path: f for f in files}
    for rel, entry in sorted(expected.items()):
        path = root / rel
        if not path.is_file():
            problems.append(f"missing: {rel}")
            continue
        size = path.stat().st_size
        if size != entry.size:
            problems.append(f"changed: {rel} ({size} bytes, expected {entry.size})")
        elif (sha := file_sha256(path)) != entry.sha256:
            problems.append(f"changed: {rel} (sha256 {sha[:12]}…, expected {entry.sha256[:12]}…)")
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if (path.is_file() or path.is_symlink()) and rel not in expected:
            problems.append(f"extra: {rel}")
    return problems
