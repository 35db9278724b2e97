"""Files in and out: atomic, durable writes, and the one reader of every JSON and TOML document.

Durability on POSIX takes two fsyncs: the file's data before the rename that publishes it, and
the directory after it (a directory holds the names; until it is synced a crash may forget the
rename, or keep the name and lose the bytes on some file systems).

Reading: every JSON or TOML document ilgate reads (its own manifests, reports, decisions and
ledger lines; a dataset's meta files; gate files, train configs, trusted keys) goes through
:func:`loads_json` / :func:`loads_toml`, which refuse what ilgate never writes and what would
otherwise end in a traceback further on: nesting deeper than :data:`MAX_DEPTH`, invalid UTF-8,
integers too long to convert, and (unless asked) NaN, Infinity and numbers that overflow to inf.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import socket
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any, NoReturn

from ilgate.errors import IlgateError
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
        if p.exists():  # a file where a folder must go: say so (mkdir would say "File exists")
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(p))
        missing.append(p)
    folder.mkdir(parents=True, exist_ok=True)
    for p in reversed(missing):
        fsync_dir(p.parent)
    return folder


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file beside it. An OSError names ``path``,
    not the temporary file (``--junit /proc/x.xml``: "/proc/x.xml: No such file or directory")."""
    path = Path(path)
    try:
        make_dirs(path.parent)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        _raise_naming(exc, path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        _raise_naming(exc, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def _raise_naming(exc: OSError, path: Path) -> NoReturn:
    """Raise ``exc`` as the same kind of OSError about ``path`` (a FileNotFoundError stays one);
    an OSError without an errno is raised as it is."""
    if exc.errno is None:
        raise exc
    raise type(exc)(exc.errno, exc.strerror, str(path)) from exc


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


# ---- reading JSON and TOML ---------------------------------------------------------------------
# The deepest document ilgate writes is a report.json, 9 levels (processor manifests and lerobot's
# processor files: 7). 64 leaves room for growth and stays far below the ~1000 Python frames the
# recursive code that reads a document afterwards (hashing, pydantic, json.dumps) may use.
MAX_DEPTH = 64


class RefusedJSON(json.JSONDecodeError):
    """JSON that parses but that ilgate refuses (too deep, not finite, not UTF-8): a
    ``json.JSONDecodeError``, so a reader that handles bad JSON handles it too."""

    def __init__(self, msg: str, doc: str = "", pos: int = 0):
        super().__init__(msg, doc, pos)
        self.args = (msg,)

    def __str__(self) -> str:
        return self.msg


def _depth_and_finite(value: Any, finite: bool) -> str | None:
    """Why ``value`` is refused (deeper than MAX_DEPTH, or a non-finite float), or None.

    Breadth first and without recursion; a node's items are looked into only when ``map(type, …)``
    finds a container or a float among them, so a multi-MB report of number lists costs a fraction
    of its json.loads (see loads_json).
    """
    level, depth = ([value] if type(value) is dict or type(value) is list else []), 0
    if finite and type(value) is float and not math.isfinite(value):
        return f"the document ({value}) is not a finite number"
    while level:
        depth += 1
        if depth > MAX_DEPTH:
            return f"nested deeper than {MAX_DEPTH} levels"
        below: list[Any] = []
        for node in level:
            items = node.values() if type(node) is dict else node
            kinds = set(map(type, items))
            if finite and float in kinds and not _all_finite(items, kinds):
                return f"{_non_finite_at(value) or 'a value'} is not a finite number"
            if dict in kinds or list in kinds:
                below.extend(x for x in items if type(x) is dict or type(x) is list)
        level = below
    return None


_NUMBERS = frozenset({float, int, bool})


def _all_finite(items: Any, kinds: set[type]) -> bool:
    """No NaN or infinity among the floats in ``items``. A sum of numbers is finite only when each
    one is, so a list of numbers (the bulk of a report) takes one C-level sum."""
    if kinds <= _NUMBERS:
        try:
            if math.isfinite(sum(items)):
                return True
        except OverflowError:  # an int too large for a float: look at each value
            pass
    return all(math.isfinite(x) for x in items if type(x) is float)


def _non_finite_at(node: Any, path: str = "") -> str | None:
    """Where the first non-finite float under ``node`` is, e.g. ``features.x.shape[0] (inf)``
    (recursive, but only ever called on a document already found no deeper than MAX_DEPTH)."""
    pairs = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, x in pairs:
        here = (f"{path}.{key}" if path else str(key)) if isinstance(node, dict) else f"{path}[{key}]"
        if isinstance(x, float) and not math.isfinite(x):
            return f"{here} ({x})"
        found = _non_finite_at(x, here)
        if found:
            return found
    return None


def _long_integer() -> str:
    return f"an integer has more than {sys.get_int_max_str_digits()} digits"


def loads_json(data: str | bytes, *, finite: bool = True) -> Any:
    """``json.loads`` for documents ilgate reads; what it refuses raises a ``json.JSONDecodeError``
    (RefusedJSON), so it drops in where ``json.loads`` was.

    Bytes must be UTF-8 (ilgate writes nothing else; json.loads would also guess UTF-16/32).
    Nesting is bounded twice: the parser's own RecursionError (json's C scanner stops at its C
    recursion limit, ~1500 levels in 3.12 whatever sys.getrecursionlimit() says; tomllib at the
    Python limit) is caught right at the call, where the stack has unwound, so it costs nothing on
    the good path and is reliable under pytest or a lowered limit; and the parsed value is then
    walked once for MAX_DEPTH, since a document the C scanner accepts at 1,000 levels would still
    exhaust the Python stack of whatever reads it next.
    """
    if isinstance(data, bytes | bytearray):
        try:
            data = bytes(data).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise RefusedJSON(f"not UTF-8 (byte {exc.start})") from None
    try:
        value = json.loads(data)  # NaN and Infinity read as floats: the walk names where they are
    except RecursionError:
        raise RefusedJSON(f"nested deeper than {MAX_DEPTH} levels") from None
    except json.JSONDecodeError:
        raise
    except ValueError:  # an integer of more than sys.get_int_max_str_digits() digits
        raise RefusedJSON(_long_integer()) from None
    why = _depth_and_finite(value, finite)
    if why:
        raise RefusedJSON(why)
    return value


def loads_toml(text: str | bytes, *, finite: bool = True) -> dict[str, Any]:
    """``tomllib.loads`` with the refusals of :func:`loads_json` (raised as TOMLDecodeError)."""
    if isinstance(text, bytes | bytearray):
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise tomllib.TOMLDecodeError(f"not UTF-8 (byte {exc.start})") from None
    try:
        value = tomllib.loads(text)
    except RecursionError:
        raise tomllib.TOMLDecodeError(f"nested deeper than {MAX_DEPTH} levels") from None
    except tomllib.TOMLDecodeError:
        raise
    except ValueError:  # an integer of more than sys.get_int_max_str_digits() digits
        raise tomllib.TOMLDecodeError(_long_integer()) from None
    why = _depth_and_finite(value, finite)
    if why:
        raise tomllib.TOMLDecodeError(why)
    return value


def read_bytes(path: Path, what: str | None = None, error: type[IlgateError] = IlgateError) -> bytes:
    """The bytes of ``path``; ``error`` naming it (``what``, default the path) when it cannot be read."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise error(f"{what or path}: no such file") from None
    except OSError as exc:
        raise error(f"{what or path}: cannot be read ({exc.strerror or exc})") from None


def read_json(path: Path, what: str | None = None, error: type[IlgateError] = IlgateError, *,
              finite: bool = True) -> Any:
    """The JSON document in ``path`` (see :func:`loads_json`); ``error("<what>: …")`` when it cannot
    be read or is refused. ``what`` defaults to the path."""
    data = read_bytes(path, what, error)
    try:
        return loads_json(data, finite=finite)
    except json.JSONDecodeError as exc:
        raise error(f"{what or path}: not valid JSON ({exc})") from None
