"""One pass over the frame data: every validity rule, and the train-only statistics.

Each data file is read once, front to back; every byte read goes to the store's writer (hashed
and staged, see :mod:`ilgate.release.blobs`) and, on the way, the file is checked and its train
frames added to the statistics. Every error names the file, the episode and the frame.

Two paths give the same checks and bit-identical statistics:

- fast (:func:`_scan_fast`): the file's footer and its small frame columns (episode_index,
  frame_index, timestamp) are read first, so the rows' episodes and splits are known; then the
  numeric columns are decoded page by page as the bytes stream past (:mod:`ilgate.release.pages`)
  and reduced by a compiled kernel. The bytes read ahead are compared with the streamed ones.
- reference (:func:`_scan_reference`): pyarrow reads the staged copy whole. Taken for any file
  the fast path does not prove clean — an unusual encoding, a null, a NaN, a short vector, a
  damaged file, a file that changed while it was read — so each error message is the one this
  path words, and a clean but unusual file still gets the same statistics.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ilgate.errors import DatasetError
from ilgate.release.blobs import BlobWriter, BlobWriters
from ilgate.release.manifest import NormStats
from ilgate.release.pages import (
    EXPONENT,
    MAX_HEADER,
    UNSIGNED,
    ChunkDecoder,
    ColumnChunk,
    NotFast,
    Truncated,
    column_chunks,
    page_header,
)
from ilgate.release.source import FRAME_COLUMNS, INFO, DatasetSource
from ilgate.release.stats import STD_FLOOR, FeatureAccumulator, finish, quantile_stride

CHECKED_FRAME_COLUMNS = ("episode_index", "frame_index", "timestamp")  # what the rules read of FRAME_COLUMNS
PASS = 1 << 20  # bytes per piece of a stretch the scan only passes through


@dataclass
class _Seen:
    where: dict[int, str] = field(default_factory=dict)  # episode -> data file holding it
    lengths: dict[int, int] = field(default_factory=dict)

    def copy(self) -> _Seen:
        return _Seen(dict(self.where), dict(self.lengths))


def scan_data(src: DatasetSource, split_of: Mapping[int, str], writers: BlobWriters,
              std_floor: float = STD_FLOOR) -> NormStats:
    """Validate and stage every data file; statistics over the frames of train episodes."""
    n_train = sum(n for ep, n in src.lengths.items() if split_of.get(ep) == "train")
    stride = quantile_stride(n_train)
    accs = {k: FeatureAccumulator(src.dim(k), stride) for k in src.numeric_features}
    seen = _Seen()
    for rel in src.data_files:
        _scan_file(src, rel, split_of, accs, seen, writers)
    for ep, n in sorted(src.lengths.items()):
        if ep not in seen.lengths:
            raise DatasetError(f"empty episode {ep}: listed in meta/episodes but no frames in data/")
        if seen.lengths[ep] != n:
            raise DatasetError(f"episode {ep}: meta/episodes gives length {n} but {seen.where[ep]} "
                               f"holds {seen.lengths[ep]} frames")
    if not any(acc.count for acc in accs.values()):
        raise DatasetError("the train split has no frames")
    return finish(accs, stride, std_floor)


def _scan_file(src: DatasetSource, rel: str, split_of: Mapping[int, str], accs: dict[str, FeatureAccumulator],
               seen: _Seen, writers: BlobWriters) -> None:
    before = ({k: a.snapshot() for k, a in accs.items()}, seen.copy())
    writer = writers.open(rel)
    stream = None
    try:
        with open(src.root / rel, "rb", buffering=0) as f:
            stream = _Stream(f, writer, writers)
            try:
                _scan_fast(src, rel, f, stream, split_of, accs, seen)
                return
            except NotFast:
                stream.drain()
    finally:
        if stream is not None:
            stream.close()
        entry = writer.close()
    # The reference path reads the staged copy: the bytes that were hashed, whatever the source does now.
    for k, snap in before[0].items():
        accs[k].restore(snap)
    seen.where, seen.lengths = before[1].where, before[1].lengths
    staged = writers.staging.blobs / entry.result().sha256
    _scan_reference(src, rel, staged.read_bytes(), split_of, accs, seen)


# ---- the fast path -----------------------------------------------------------------------------
def _scan_fast(src: DatasetSource, rel: str, f, stream: _Stream, split_of: Mapping[int, str],
               accs: dict[str, FeatureAccumulator], seen: _Seen) -> None:
    fd = f.fileno()
    size = os.fstat(fd).st_size
    meta, footer = _footer(fd, size)
    names = set(meta.schema.to_arrow_schema().names)
    if any(key not in names for key in src.parquet_features) or meta.num_rows == 0:
        raise NotFast("a missing column or no rows")
    ahead: dict[int, bytes] = {}  # chunk start -> bytes read ahead (compared when streamed)
    frames = {}
    for key in CHECKED_FRAME_COLUMNS:
        chunks = column_chunks(meta, key, 1, size)
        for c in chunks:
            ahead[c.start] = os.pread(fd, c.end - c.start, c.start)
        frames[key] = np.concatenate([_decode_ahead(c, ahead[c.start]) for c in chunks])[:, 0]
    ep = frames["episode_index"].astype(np.int64, copy=False)
    fi = frames["frame_index"].astype(np.int64, copy=False)
    train = _check_frames(src, rel, ep, fi, lambda: frames["timestamp"], split_of, seen)  # (n,) bool

    kernel = {k: acc for k, acc in accs.items() if src.dim(k) > 1}  # D = 1: numpy (see stats.py)
    gathered: dict[str, list[np.ndarray]] = {k: [] for k in accs if k not in kernel}
    # (start, end, the column chunk to stream or None, bytes already read or None)
    regions: list[tuple[int, int, ColumnChunk | None, bytes | None]] = [(c.start, c.end, c, None) for cs in
               (column_chunks(meta, k, src.dim(k), size) for k in accs) for c in cs]
    regions += [(start, start + len(data), None, data) for start, data in ahead.items()]
    regions.append((size - len(footer), size, None, footer))
    regions.sort(key=lambda r: r[0])
    for (_, end, _, _), (start, _, _, _) in zip(regions, regions[1:], strict=False):
        if start < end:
            raise NotFast("overlapping column chunks")
    for start, end, chunk, expected in regions:
        stream.skip_to(start)
        if chunk is None:
            if bytes(stream.take(end - start)) != expected:
                raise NotFast("the file changed while it was read")
            continue
        decoder = ChunkDecoder(chunk)
        acc = kernel.get(chunk.column)
        while stream.pos < end:
            header, n = stream.header(end)
            if stream.pos + n + header.compressed > end:
                raise NotFast(f"{chunk.column}: a page runs past its chunk")
            page = stream.take(n + header.compressed)
            out = decoder.page(header, page[n:])
            if out is None:
                continue
            row0, x = out
            if acc is None:
                gathered[chunk.column].append(x.copy())
            elif x.dtype not in EXPONENT:
                raise NotFast(f"{chunk.column}: integer values")
            elif not acc.add_rows(
                x, x.view(UNSIGNED[x.dtype]), EXPONENT[x.dtype], train[row0 : row0 + len(x)], row0
            ):
                raise NotFast(f"{chunk.column}: Inf or NaN")
        decoder.finish()
    stream.expect_eof(size)
    for key, acc in kernel.items():
        if not acc.end_file():
            raise NotFast(f"{key}: Inf or NaN")
    for key, parts in gathered.items():
        x = np.concatenate(parts)  # (n, 1)
        if not np.isfinite(x).all():
            raise NotFast(f"{key}: Inf or NaN")
        accs[key].add(x, None if train.all() else train)


def _footer(fd: int, size: int) -> tuple[pq.FileMetaData, bytes]:
    """The file's metadata, read from its end, and the bytes it came from (footer + length + magic)."""
    if size < 12:
        raise NotFast("too small for parquet")
    tail = os.pread(fd, 8, size - 8)
    n = int.from_bytes(tail[:4], "little")
    if tail[4:] != b"PAR1" or not 0 < n <= size - 12:
        raise NotFast("no parquet footer")
    footer = os.pread(fd, n + 8, size - 8 - n)
    try:
        meta = pq.read_metadata(pa.BufferReader(b"PAR1" + footer))
    except (pa.ArrowException, OSError) as exc:
        raise NotFast(str(exc)) from exc
    return meta, footer


def _decode_ahead(chunk: ColumnChunk, data: bytes) -> np.ndarray:
    """All values of a column chunk whose bytes are in hand: (rows, 1)."""
    view = memoryview(data)
    decoder = ChunkDecoder(chunk)
    parts, pos = [], 0
    while pos < len(view):
        header, n = page_header(view[pos:pos + MAX_HEADER])
        body = view[pos + n:pos + n + header.compressed]
        if len(body) != header.compressed:
            raise NotFast(f"{chunk.column}: a page runs past its chunk")
        out = decoder.page(header, body)
        if out is not None:
            parts.append(out[1].copy())
        pos += n + header.compressed
    decoder.finish()
    return np.concatenate(parts) if parts else np.zeros((0, 1), chunk.dtype)


class _Stream:
    """A file read front to back into pooled buffers; each byte goes to the writer once, in order.

    ``pos`` is the file offset of the next byte to consume; ``take`` consumes bytes and returns
    them contiguous (valid until the buffer is released, i.e. until the stream moves on).
    """

    def __init__(self, f, writer: BlobWriter, writers: BlobWriters):
        self.f, self.writer, self.writers = f, writer, writers
        self.buf = writers.buffer()
        self.view = memoryview(self.buf)
        self.lo = self.hi = 0  # buf[lo:hi]: read, not yet consumed
        self.pos = 0

    def _ensure(self, n: int) -> int:
        """Make up to n unconsumed bytes available from ``lo`` (fewer only at the end of the file)."""
        if self.hi - self.lo >= n:
            return n
        if self.lo + n > len(self.buf):  # does not fit: move the unconsumed tail to a fresh buffer
            new = self.writers.buffer(n)
            tail = self.hi - self.lo
            new[:tail] = self.view[self.lo:self.hi]
            self.writer.release(self.buf)
            self.buf, self.view, self.lo, self.hi = new, memoryview(new), 0, tail
        while self.hi - self.lo < n:
            got = self.f.readinto(self.view[self.hi:self.lo + n])
            if not got:
                break
            self.hi += got
        return self.hi - self.lo

    def take(self, n: int) -> memoryview:
        if self._ensure(n) < n:
            raise NotFast("the file is shorter than its footer says")
        piece = self.view[self.lo:self.lo + n]
        self.lo += n
        self.pos += n
        self.writer.push(piece)
        return piece

    def header(self, end: int):
        """The page header at ``pos`` (not consumed) and its length."""
        want = min(256, end - self.pos)
        while True:
            have = self._ensure(want)
            try:
                return page_header(self.view[self.lo:self.lo + have])
            except Truncated:
                if have < want or want >= min(MAX_HEADER, end - self.pos):
                    raise NotFast("a page header runs past its chunk") from None
                want = min(want * 8, MAX_HEADER, end - self.pos)

    def skip_to(self, offset: int) -> None:
        if offset < self.pos:
            raise NotFast("column chunks out of order")
        while self.pos < offset:
            self.take(min(PASS, offset - self.pos))

    def drain(self) -> None:
        """Pass the rest of the file through (the reference path then reads the staged copy)."""
        while self._ensure(PASS):
            self.take(self.hi - self.lo)

    def expect_eof(self, size: int) -> None:
        if self.pos != size or self._ensure(1):
            raise NotFast("the file changed size while it was read")

    def close(self) -> None:
        if self.hi > self.lo:  # read but never consumed (a failed check): still the file's bytes
            self.take(self.hi - self.lo)
        self.writer.release(self.buf)


# ---- the reference path ------------------------------------------------------------------------
def _scan_reference(src: DatasetSource, rel: str, data: bytes, split_of: Mapping[int, str],
                    accs: dict[str, FeatureAccumulator], seen: _Seen) -> None:
    try:
        pf = pq.ParquetFile(pa.BufferReader(data))
        names = set(pf.schema_arrow.names)
    except Exception as exc:  # pyarrow raises ArrowInvalid, OSError, ... on a damaged file
        raise DatasetError(f"{src.root / rel}: not a readable parquet file: {exc}") from exc
    for key in src.parquet_features:
        if key not in names:
            raise DatasetError(f"{src.root / rel}: missing column {key!r} (declared in {INFO})")
    table = pf.read(columns=[*FRAME_COLUMNS, *src.numeric_features])
    n = table.num_rows
    if n == 0:
        return
    ep = _ints(table, "episode_index", src, rel)
    fi = _ints(table, "frame_index", src, rel)
    at = _Locator(src, rel, ep, fi)
    train_rows = _check_frames(
        src, rel, ep, fi, lambda: _floats(table, "timestamp", 1, at)[:, 0], split_of, seen
    )

    # Numeric features: right length, finite; train frames into the statistics. One sum over all
    # rows finds any NaN/Inf (either poisons it), so the exact place is searched only on failure.
    for key, acc in accs.items():
        x = _floats(table, key, src.dim(key), at)  # (n, D)
        if not np.isfinite(np.add.reduce(x, axis=0, dtype=np.float64)).all():
            _check_finite(x, 0, at, key)
        acc.add(x, None if train_rows.all() else train_rows)


def _check_frames(
    src: DatasetSource,
    rel: str,
    ep: np.ndarray,
    fi: np.ndarray,
    timestamps: Callable[[], np.ndarray],
    split_of: Mapping[int, str],
    seen: _Seen,
) -> np.ndarray:
    """The episode, frame_index and timestamp rules of one file; its rows' train flags (n,).

    ``timestamps`` is read only after the episode and frame rules passed (the order of the errors)."""
    n = len(ep)
    at = _Locator(src, rel, ep, fi)

    # Episodes: contiguous runs, each new to the dataset, frame_index 0..n-1.
    starts = np.concatenate([[0], np.flatnonzero(np.diff(ep)) + 1])  # (R,)
    ends = np.concatenate([starts[1:], [n]])
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        e = int(ep[a])
        if e in seen.lengths:
            raise DatasetError(f"duplicate episode index {e}: frames of it in {seen.where[e]} and again "
                               f"in {rel} (rows {a}..{b - 1})")
        if e not in src.lengths:
            raise DatasetError(f"{src.root / rel}: episode {e} has frames but is not listed in meta/episodes")
        seen.where[e], seen.lengths[e] = rel, b - a
    expected = np.arange(n) - np.repeat(starts, ends - starts)  # (n,) frame index within its run
    bad = np.flatnonzero(fi != expected)
    if bad.size:
        r = int(bad[0])
        if fi[r] == 0:
            raise DatasetError(f"duplicate episode index {int(ep[r])}: {rel} starts it again at row {r} "
                               f"(frame_index restarts at 0 after frame {int(fi[r - 1])})")
        raise DatasetError(f"{src.root / rel}: frame_index of episode {int(ep[r])} jumps to {int(fi[r])} "
                           f"where {int(expected[r])} was expected")

    # Timestamps: finite, increasing, spaced 1/fps within an episode.
    ts = timestamps().astype(np.float64)  # (n,)
    _check_finite(ts[:, None], 0, at, "timestamp")
    same = ep[1:] == ep[:-1]  # (n-1,) consecutive rows of one episode
    dt = np.diff(ts)
    back = np.flatnonzero(same & (dt <= 0))
    if back.size:
        r = int(back[0]) + 1
        raise DatasetError(f"{src.root / rel}: timestamps go backwards in {at(r)} "
                           f"({ts[r]:.6g} s after {ts[r - 1]:.6g} s at the frame before)")
    tol = 1e-4 + 2.0 ** -22 * float(np.abs(ts).max())  # lerobot's own 1e-4 s, plus float32 rounding
    off = np.flatnonzero(same & (np.abs(dt - 1.0 / src.fps) > tol))
    if off.size:
        r = int(off[0]) + 1
        raise DatasetError(f"{src.root / rel}: fps {src.fps} in {INFO} disagrees with the timestamps: "
                           f"{at(r)} is {dt[r - 1]:.6g} s after the frame before "
                           f"({1.0 / dt[r - 1]:.4g} fps)")
    is_train = np.fromiter((split_of.get(e) == "train" for e in ep[starts].tolist()), bool, len(starts))
    return np.repeat(is_train, ends - starts)  # (n,) bool


class _Locator:
    """Turns a row number into 'episode E, frame F'."""

    def __init__(self, src: DatasetSource, rel: str, ep: np.ndarray, fi: np.ndarray):
        self.src, self.rel, self.ep, self.fi = src, rel, ep, fi

    def __call__(self, row: int) -> str:
        return f"episode {int(self.ep[row])}, frame {int(self.fi[row])}"

    def error(self, message: str) -> DatasetError:
        return DatasetError(f"{self.src.root / self.rel}: {message}")


def _check_finite(x: np.ndarray, offset: int, at: _Locator, key: str) -> None:
    bad_rows = np.flatnonzero(~np.isfinite(x).all(axis=1))
    if bad_rows.size:
        r = int(bad_rows[0])
        c = int(np.flatnonzero(~np.isfinite(x[r]))[0])
        kind = "NaN" if np.isnan(x[r, c]) else "Inf"
        raise at.error(f"{kind} in column {key!r} at {at(offset + r)} (component {c})")


def _ints(table: pa.Table, key: str, src: DatasetSource, rel: str) -> np.ndarray:
    col = table.column(key)
    if col.null_count:
        raise DatasetError(f"{src.root / rel}: column {key!r} has {col.null_count} empty value(s)")
    return col.to_numpy().astype(np.int64, copy=False)


def _floats(table: pa.Table, key: str, dim: int, at: _Locator) -> np.ndarray:
    """(n, dim) float array of a scalar, list or fixed_size_list column; checks vector lengths."""
    col = table.column(key)
    arr = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
    if arr.null_count:
        r = int(np.flatnonzero(arr.is_null().to_numpy(zero_copy_only=False))[0])
        raise at.error(f"column {key!r} has an empty value at {at(r)}")
    typ = arr.type
    if pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ) or pa.types.is_large_list(typ):
        if pa.types.is_fixed_size_list(typ):
            if typ.list_size != dim:
                raise at.error(f"column {key!r} holds vectors of length {typ.list_size} (from {at(0)}); "
                               f"{INFO} declares {dim}")
        else:
            lengths = pc.list_value_length(arr).to_numpy(zero_copy_only=False)
            bad = np.flatnonzero(lengths != dim)
            if bad.size:
                r = int(bad[0])
                raise at.error(f"column {key!r} has a vector of length {int(lengths[r])} at {at(r)}; "
                               f"{INFO} declares {dim}")
        values = arr.flatten()
        if values.null_count:
            raise at.error(f"column {key!r} has an empty component")
        if not pa.types.is_floating(values.type):
            raise at.error(f"column {key!r} holds {values.type} vectors; {INFO} declares a float feature")
        return values.to_numpy(zero_copy_only=False).reshape(len(arr), dim)
    if not pa.types.is_floating(typ) and not pa.types.is_integer(typ):
        raise at.error(f"column {key!r} has type {typ}; {INFO} declares a float feature of length {dim}")
    if dim != 1:
        raise at.error(
            f"column {key!r} holds scalars (from {at(0)}); {INFO} declares vectors of length {dim}"
        )
    return arr.to_numpy(zero_copy_only=False).reshape(-1, 1)
