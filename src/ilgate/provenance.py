"""Where a checkpoint's code and libraries came from: commit, dirty flag, code and dependency digests.

Computed once per process: two trainings in one process (a test, a ladder) must see the same
provenance even while someone edits the tree beside them.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import platform
import subprocess
import sys
from pathlib import Path

import ilgate
from ilgate.hashing import digest, file_sha256

_PACKAGE = Path(ilgate.__file__).resolve().parent
KEY_PACKAGES = ("torch", "lerobot", "numpy", "safetensors", "pydantic", "pyarrow")
# The hash-pinned lock files `make setup` installs (step 1, then robosuite + mink with --no-deps).
LOCK_FILES = ("requirements/lock.txt", "requirements/nodeps.lock.txt")
# Where `make setup` records, inside the environment, the digest of the lock files it installed.
LOCK_STAMP = "ilgate-lock.sha256"


def _git(*args: str) -> str | None:
    repo = _PACKAGE.parents[1]  # src/ilgate -> the repository root in a source checkout
    try:
        out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@functools.cache
def code_commit() -> tuple[str, bool]:
    """(commit, dirty): `git rev-parse HEAD` and whether tracked files differ from it."""
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return "unknown", False
    status = _git("status", "--porcelain", "--untracked-files=no")
    return commit, bool(status)


@functools.cache
def code_digest() -> str:
    """Digest of ilgate's own source files as they are now (covers what a dirty tree changed)."""
    files = sorted(p for p in _PACKAGE.rglob("*") if p.is_file() and p.suffix in (".py", ".toml")
                   and "__pycache__" not in p.parts)
    return digest([[p.relative_to(_PACKAGE).as_posix(), file_sha256(p)] for p in files])


@functools.cache
def dependencies() -> tuple[str, dict[str, str]]:
    """(digest of every installed distribution's name and version, versions of the key ones)."""
    seen: dict[str, str] = {}
    for dist in importlib.metadata.distributions():
        name = (dist.metadata["Name"] or "").lower().replace("_", "-")
        if name and name != "ilgate":
            seen[name] = dist.version
    key = {"python": platform.python_version(), **{p: seen.get(p, "absent") for p in KEY_PACKAGES}}
    return digest(sorted(seen.items())), key


def lock_files_digest(repo: Path) -> str:
    """Digest of a checkout's lock files: sha256 of what `sha256sum requirements/lock.txt
    requirements/nodeps.lock.txt` prints, exactly as tools/setup_venv.sh computes it."""
    listing = "".join(f"{hashlib.sha256((repo / name).read_bytes()).hexdigest()}  {name}\n"
                      for name in LOCK_FILES)
    return hashlib.sha256(listing.encode()).hexdigest()


@functools.cache
def lock_digest() -> str:
    """The dependency digest: the lock files this environment was installed from.

    `make setup` writes it into the venv (<sys.prefix>/ilgate-lock.sha256) when it installs the
    lock, so it names what is installed even if the checkout's lock has moved on since. Outside
    such a venv, the source checkout's lock files; with neither, "unlocked-" + the digest of the
    installed distributions (`dependencies()`), so an unlocked environment never passes for a
    locked one.
    """
    stamp = Path(sys.prefix) / LOCK_STAMP
    if stamp.is_file():
        return stamp.read_text().strip()
    repo = _PACKAGE.parents[1]
    if all((repo / name).is_file() for name in LOCK_FILES):
        return lock_files_digest(repo)
    return "unlocked-" + dependencies()[0]
