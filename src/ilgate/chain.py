"""A hash-chained JSON-lines file: the one format of the ledger and of the attempt log.

Each line is one entry in canonical JSON. It carries its position (``seq``), the digest of the
line before it (``prev``; :data:`GENESIS` for the first) and its own digest of every other field
as written, so deleting, reordering or editing a line breaks the chain, which :meth:`ChainedLog.read`
reports as an ``IntegrityError`` naming the line and its sequence number.

A crash mid-append can leave a torn last line: bytes after the last newline that are no JSON
entry, or a last line of NUL bytes only (zero-filled). Only the last line can be torn. It is
never silently dropped and never blocks: reading skips it with a warning
(:class:`~ilgate.errors.IlgateWarning`), and the next append moves it aside to
``<file>.torn-<sha256>`` and says so. Any other bad line — a complete line that does not parse,
fails its digest, or carries a NUL among its content — is corruption: an IntegrityError, and
nothing is moved aside or renumbered. Appends hold an exclusive lock on the file itself.
"""

from __future__ import annotations

import fcntl
import json
import os
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar, cast

from pydantic import Field, ValidationError

from ilgate.errors import IlgateWarning, IntegrityError
from ilgate.fsio import append_line, atomic_write_bytes, loads_json
from ilgate.hashing import canonical_json, digest_without, sha256_bytes
from ilgate.verdicts import Frozen

GENESIS = "0" * 64  # the `prev` of the first entry


class ChainEntry(Frozen):
    """What every line of a chained file carries (the rest is the kind's own)."""

    seq: int = Field(description="0-based position in the file")
    prev: str = Field(description="digest of the entry before (GENESIS for the first)")
    digest: str = Field(description="digest of every other field, as written")


E = TypeVar("E", bound=ChainEntry)


@dataclass(frozen=True)
class TornTail:
    """The bytes after a chained file's last complete line: a write interrupted mid-append."""

    offset: int  # where the last complete line ends
    data: bytes
    what: str = "ledger"  # the file's name in messages

    def describe(self, path: Path) -> str:
        return (f"{self.what} {path}: its last line is torn ({len(self.data)} bytes after the last complete "
                f"entry, a write interrupted mid-append); it is not an entry")


class ChainedLog(Generic[E]):
    """One chained file of entries of type :attr:`entry_model`; subclasses append their own kind."""

    entry_model: ClassVar[type[ChainEntry]]
    what: ClassVar[str]  # the file's name in messages: "ledger", "attempt log"
    appender: ClassVar[str]  # what appends to it, for "the next … sets it aside"

    def __init__(self, path: Path):
        self.path = Path(path)

    # ---- reading ------------------------------------------------------------------------
    def read(self) -> tuple[list[E], TornTail | None]:
        """The entries (chain verified; IntegrityError) and the torn tail after them, if any."""
        if not self.path.exists():
            return [], None
        data = self.path.read_bytes()
        lines = data.split(b"\n")
        # A complete append ends with "\n": what follows the last one is a tail. A crash can also
        # leave the tail zero-filled (the size reached the disk, the bytes did not): a last line
        # of NUL bytes only. A line with content and a NUL in it is corruption, not a torn write:
        # it is read as an entry, and fails as one.
        tail_at = len(data) - len(lines[-1])
        if lines[-1] == b"" and len(lines) > 1 and lines[-2] and not lines[-2].strip(b"\x00"):
            tail_at -= len(lines[-2]) + 1
            lines = lines[:-1]
        complete = lines[:-1]
        out: list[E] = []
        prev = GENESIS
        for lineno, line in enumerate(complete, 1):
            if line.strip():
                entry = self._entry(line, f"{self.path}:{lineno}", len(out), prev)
                out.append(entry)
                prev = entry.digest
        tail = lines[-1]
        if not tail:
            return out, None
        try:
            loads_json(tail)
        except (json.JSONDecodeError, UnicodeDecodeError):
            # No prefix of a JSON object is one: this is a write that did not finish.
            return out, TornTail(offset=tail_at, data=data[tail_at:], what=self.what)
        # A whole entry whose newline was lost is still an entry (and checked as one).
        out.append(self._entry(tail, f"{self.path}:{len(lines)}", len(out), prev))
        return out, None

    def _entry(self, line: bytes, where: str, seq: int, prev: str) -> E:
        where = f"{where} (entry {seq})"
        try:
            raw = loads_json(line)
            entry = cast(E, self.entry_model.model_validate(raw))
        except (json.JSONDecodeError, UnicodeDecodeError, ValidationError) as exc:
            raise IntegrityError(f"{self.what} {where} is not a valid entry: "
                                 f"{str(exc).splitlines()[0]}") from exc
        # The digest is of the line as written (older entries have fewer fields).
        if digest_without(raw) != entry.digest:
            raise IntegrityError(f"{self.what} {where}: entry digest does not match its content "
                                 f"(edited after it was written)")
        if entry.prev != prev:
            raise IntegrityError(f"{self.what} {where}: chain broken, prev {entry.prev[:12]} is not "
                                 f"the digest of the entry before it ({prev[:12]})")
        if entry.seq != seq:
            raise IntegrityError(f"{self.what} {where}: seq {entry.seq}, expected {seq} "
                                 "(an entry was removed or inserted)")
        return entry

    def entries(self) -> list[E]:
        """Every entry, oldest first, after verifying the whole chain (a torn tail: a warning)."""
        entries, torn = self.read()
        if torn is not None:
            warnings.warn(IlgateWarning(f"{torn.describe(self.path)}; the next {self.appender} sets it "
                                        "aside"), stacklevel=2)
        return entries

    def torn_tail(self) -> TornTail | None:
        return self.read()[1]

    def head(self) -> str:
        """The digest of the newest entry (GENESIS for an empty file)."""
        entries = self.entries()
        return entries[-1].digest if entries else GENESIS

    # ---- writing ------------------------------------------------------------------------
    @contextmanager
    def _locked(self) -> Iterator[None]:
        """An exclusive lock on the file itself, so two runs cannot both append seq n."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def _set_aside(self, torn: TornTail) -> Path:
        """Move a torn tail to ``<file>.torn-<sha256[:12]>`` and cut the file back to its last
        complete line (called under the lock, where nobody else is appending)."""
        aside = self.path.with_name(f"{self.path.name}.torn-{sha256_bytes(torn.data)[:12]}")
        atomic_write_bytes(aside, torn.data)
        with open(self.path, "r+b") as f:
            f.truncate(torn.offset)
            f.flush()
            os.fsync(f.fileno())
        warnings.warn(IlgateWarning(f"{torn.describe(self.path)}: set aside as {aside.name}, and the "
                                    "entries before it kept"), stacklevel=4)
        return aside

    def _read_to_append(self) -> list[E]:
        """Under the lock: the entries, a torn tail set aside first."""
        entries, torn = self.read()
        if torn is not None:
            self._set_aside(torn)
        return entries

    def _sealed(self, draft: Mapping[str, Any]) -> E:
        """The entry ``draft`` (a ``digest`` in it is ignored) with its digest."""
        return cast(E, self.entry_model.model_validate({**draft, "digest": digest_without(draft)}))

    def _write(self, entry: E) -> None:
        """Append ``entry`` as one canonical line (under the lock)."""
        line = canonical_json(entry.model_dump(mode="json")).decode("utf-8")
        if self.path.stat().st_size and not self.path.read_bytes().endswith(b"\n"):
            line = "\n" + line  # the last entry lost only its newline
        append_line(self.path, line)
