"""Atomic, durable file writes: a file appears whole or not at all, and stays after a power loss.

Durability on POSIX takes two fsyncs: the file's data before the rename that publishes it, and
the directory after it (a directory holds the names; until it is synced a crash may forget the
rename, or keep the name and lose the bytes on some file systems).
"""

from __future__ import annotations

import errno
import os
import shutil
import socket
import tempfile
from pathlib import Path
from typing import Any

from ilgate.hashing import pretty_json


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates 0600 files; a written artifact gets the mode an ordinary open() would give.
_FILE_MODE = 0o666 & ~_umask()


def fsync_dir(folder: Path) -> None:
    """Make the names in ``folder`` (a rename, a new file or link) durable."""
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno != errno.EINVAL:  # a file system that cannot sync directories has nothing to do
            raise
    finally:
        os.close(fd)


def fsync_file(path: Path) -> None:
    """Make ``path``'s bytes durable (a file written by someone else's code, e.g. a copy)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(folder: Path) -> None:
    """Every file and folder under ``folder``, and ``folder`` itself, before it is renamed into place."""
    for here, _dirs, names in os.walk(folder, topdown=False):
        for name in names:
            if not os.path.islink(os.path.join(here, name)):
                fsync_file(Path(here) / name)
        fsync_dir(Path(here))


def make_dirs(folder: Path) -> Path:
    """``mkdir -p``, and each new folder's name made durable in its parent."""
    folder = Path(folder)
    missing = []
    for p in (folder, *folder.parents):
        if p.is_dir():
            break
        missing.append(p)
    folder.mkdir(parents=True, exist_ok=True)
    for p in reversed(missing):
        fsync_dir(p.parent)
    return folder


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    path = Path(path)
    make_dirs(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path, value: Any) -> Path:
    """Pretty, canonical JSON (sorted keys, fixed float format)."""
    return atomic_write_bytes(path, pretty_json(value))


def append_line(path: Path, line: str) -> None:
    """Append one line and fsync (the ledger is append-only; each line is one whole record)."""
    path = Path(path)
    make_dirs(path.parent)
    created = not path.exists()
    with open(path, "a", encoding="utf-8") as f:
        f.write(line.rstrip("\n") + "\n")
        f.flush()
        os.fsync(f.fileno())
    if created:
        fsync_dir(path.parent)


# ---- staging folders: work in progress that a killed process leaves behind -----------------------
def staging_prefix(kind: str) -> str:
    """``<kind>-<host>-``: the host is in the name because a workspace or store may be shared
    between machines, and a process id means something only on the machine that issued it."""
    return f"{kind}-{socket.gethostname().replace('/', '_')}-"


def staging_dir(parent: Path, kind: str, tag: str) -> Path:
    """This process's staging folder for ``tag``: ``<kind>-<host>-<pid>-<tag>`` in ``parent``."""
    return Path(parent) / f"{staging_prefix(kind)}{os.getpid()}-{tag}"


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def sweep_dead_stagings(parent: Path, kind: str) -> list[Path]:
    """Remove the ``kind`` staging folders of processes on this machine that no longer run (a
    SIGKILL or power loss leaves them); another host's, or a live process's, are left alone."""
    prefix, removed = staging_prefix(kind), []
    for folder in sorted(Path(parent).glob(f"{prefix}*")):
        pid = folder.name[len(prefix):].split("-", 1)[0]
        if pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed
