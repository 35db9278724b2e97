"""Staged files hashed and written on worker threads while the freeze reads the next bytes.

A freeze must read, hash and store every byte; sha256 runs at ~1.3 GB/s a core here, so hashing
is most of its work. The reader (:mod:`ilgate.release.scan`) reads a file front to back into
buffers from a shared pool and pushes each piece it has consumed, in order, to the file's
:class:`BlobWriter`; a worker thread hashes the piece, writes it to the staging folder and hands
the buffer back to the pool (hashlib and file writes release the GIL, so two files hash on two
cores while the reader decodes a third). With ``jobs=1`` the reader's own thread hashes and
writes each piece as it is pushed, while it is still in the CPU cache.

A blob's name is the digest of the bytes written, which are the bytes the reader checked; the
file is synced (on a background thread) before it is named, as the store requires.
"""

from __future__ import annotations

import os
import queue
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from ilgate.hashing import sha256_hasher
from ilgate.release.manifest import FileEntry
from ilgate.release.store import Staging

BUFFER = 4 << 20  # bytes per pooled buffer: a few of lerobot's ~1 MB parquet pages
COPY_CHUNK = 1 << 20  # reads of a file copied whole (hashlib's limit is reached at 64 KiB+)
MAX_BUFFERS = 16  # 64 MB in flight at most, whatever the core count (the freeze's memory stays bounded)


class BlobWriters:
    """The worker threads and buffer pool of one freeze; leaving the context waits for them."""

    def __init__(self, staging: Staging, jobs: int):
        self.staging = staging
        self.jobs = max(1, int(jobs))
        self._pool: queue.SimpleQueue[bytearray] = queue.SimpleQueue()
        for _ in range(2 if self.jobs == 1 else min(4 * self.jobs + 2, MAX_BUFFERS)):
            self._pool.put(bytearray(BUFFER))
        self._workers = (
            ThreadPoolExecutor(self.jobs, thread_name_prefix="ilgate-hash") if self.jobs > 1 else None
        )
        self._syncer = ThreadPoolExecutor(1, thread_name_prefix="ilgate-sync")  # fsync waits on the disk
        self._futures: list[Future] = []

    # ---- buffers -------------------------------------------------------------------------------
    def buffer(self, size: int = BUFFER) -> bytearray:
        """A free buffer of at least ``size`` bytes (blocks while every pooled one is in flight)."""
        if size > BUFFER:
            return bytearray(size)  # an oversized page: a buffer of its own, not pooled
        return self._pool.get()

    def give_back(self, buf: bytearray) -> None:
        if len(buf) == BUFFER:
            self._pool.put(buf)

    # ---- files ---------------------------------------------------------------------------------
    def open(self, rel: str) -> BlobWriter:
        writer = BlobWriter(self, rel, self._part())
        if self._workers is not None:
            writer.future = self._workers.submit(writer._drain)
            self._futures.append(writer.future)
        return writer

    def copy(self, rel: str, path: Path) -> Future:
        """Stage a whole file (read, hash, write, sync) on a worker; its FileEntry when done."""
        future = (self._workers or self._syncer).submit(self._copy, rel, Path(path), self._part())
        self._futures.append(future)
        return future

    def _copy(self, rel: str, path: Path, tmp: Path) -> FileEntry:
        h = sha256_hasher()
        buf = bytearray(COPY_CHUNK)
        view = memoryview(buf)
        size = 0
        with open(path, "rb", buffering=0) as src, open(tmp, "wb", buffering=0) as out:
            while n := src.readinto(buf):
                h.update(view[:n])
                _write_all(out.fileno(), view[:n])
                size += n
            os.fsync(out.fileno())
        return self.staging.record(rel, tmp, h.hexdigest(), size)

    def _part(self) -> Path:
        return self.staging.new_part()

    def sync_and_record(self, rel: str, tmp: Path, fd: int, sha: str, size: int) -> Future:
        def finish() -> FileEntry:
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            return self.staging.record(rel, tmp, sha, size)

        future = self._syncer.submit(finish)
        self._futures.append(future)
        return future

    def __enter__(self) -> BlobWriters:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        try:
            for future in self._futures:
                if exc_type is None:
                    future.result()
                else:
                    future.exception()  # wait, but let the first error stand
        finally:
            if self._workers is not None:
                self._workers.shutdown(wait=True)
            self._syncer.shutdown(wait=True)


_CLOSE = object()


class BlobWriter:
    """One staged file, fed in order: ``push`` pieces, ``release`` buffers, ``close`` once."""

    def __init__(self, writers: BlobWriters, rel: str, tmp: Path):
        self.writers, self.rel, self.tmp = writers, rel, tmp
        self.fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.hash = sha256_hasher()
        self.size = 0
        self.future: Future | None = None  # the worker's drain (threaded) and then the record
        self._queue: queue.SimpleQueue | None = queue.SimpleQueue() if writers._workers is not None else None
        self._error: BaseException | None = None

    def push(self, piece: memoryview) -> None:
        """Bytes the reader has consumed (a view of a pooled buffer: not reused before ``release``)."""
        if self._queue is None:
            self._write(piece)
        else:
            self._queue.put(piece)

    def release(self, buf: bytearray) -> None:
        """The reader is done with ``buf``; it returns to the pool once its pieces are written."""
        if self._queue is None:
            self.writers.give_back(buf)
        else:
            self._queue.put(buf)

    def close(self) -> Future:
        """No more pieces; a future of the FileEntry (hashed, written, synced, named)."""
        if self._queue is None:
            if self._error is not None:
                os.close(self.fd)
                failed: Future = Future()
                failed.set_exception(self._error)
                return failed
            self.future = self.writers.sync_and_record(
                self.rel, self.tmp, self.fd, self.hash.hexdigest(), self.size
            )
            return self.future
        self._queue.put(_CLOSE)
        done: Future = Future()

        def chain(f: Future) -> None:
            if f.exception() is not None:
                done.set_exception(f.exception())
            else:
                f.result().add_done_callback(lambda g: _copy_outcome(g, done))

        drained = self.future
        assert drained is not None, "threaded mode starts the drain when the writer is made"
        drained.add_done_callback(chain)
        return done

    def _write(self, piece: memoryview) -> None:
        if self._error is not None:
            return
        try:
            self.hash.update(piece)
            _write_all(self.fd, piece)
            self.size += len(piece)
        except BaseException as exc:  # disk full, ...: keep draining so buffers return, report at close
            self._error = exc

    def _drain(self) -> Future:
        """The worker's loop (threaded mode): pieces and buffers in order until close."""
        pieces = self._queue
        assert pieces is not None, "only threaded mode drains"
        while (item := pieces.get()) is not _CLOSE:
            if isinstance(item, bytearray):
                self.writers.give_back(item)
            else:
                self._write(item)
        if self._error is not None:
            os.close(self.fd)
            raise self._error
        return self.writers.sync_and_record(self.rel, self.tmp, self.fd, self.hash.hexdigest(), self.size)


def _copy_outcome(src: Future, dst: Future) -> None:
    if src.exception() is not None:
        dst.set_exception(src.exception())
    else:
        dst.set_result(src.result())


def _write_all(fd: int, view: memoryview) -> None:
    while view:
        n = os.write(fd, view)
        view = view[n:]
