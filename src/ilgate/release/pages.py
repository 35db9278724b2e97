"""Parquet column chunks read page by page: the freeze's fast path over a data file's columns.

pyarrow reads a ``fixed_size_list<float>`` column by assembling records from repetition and
definition levels value by value (~0.1 s for a 56 MB column here, more than the sha256 of the
same bytes). A freeze needs less: proof that every row holds exactly D values and no null, and
the values themselves. So this module walks a column chunk's pages on its own: it parses each
page header (Thrift compact protocol), decompresses the page with pyarrow's codec, checks the
levels with a compiled kernel (every definition level at its maximum; a repetition level of 0
exactly every D values) and hands back the values as a numpy view of the decompressed page.

It understands what lerobot's writer (pyarrow) produces: data pages v1 and v2, PLAIN and
dictionary encodings, RLE levels, the codecs pyarrow ships. Anything else — another encoding,
a null, a short row, a page that does not add up — raises :class:`NotFast`, and the caller
reads the file with pyarrow instead (the reference path), which gives the exact error message,
or the same values.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ilgate.release import kernels

# parquet.thrift enums
DATA_PAGE, INDEX_PAGE, DICTIONARY_PAGE, DATA_PAGE_V2 = 0, 1, 2, 3
PLAIN, PLAIN_DICTIONARY, RLE, RLE_DICTIONARY = 0, 2, 3, 8
CODECS = {"UNCOMPRESSED": None, "SNAPPY": "snappy", "GZIP": "gzip", "BROTLI": "brotli", "ZSTD": "zstd",
          "LZ4_RAW": "lz4_raw"}  # parquet's old "LZ4" is framed differently by some writers: not here
PHYSICAL: dict[str, np.dtype] = {
    "FLOAT": np.dtype("<f4"),
    "DOUBLE": np.dtype("<f8"),
    "INT64": np.dtype("<i8"),
    "INT32": np.dtype("<i4"),
}
EXPONENT = {np.dtype("<f4"): np.uint32(0x7F800000), np.dtype("<f8"): np.uint64(0x7FF0000000000000)}
UNSIGNED = {np.dtype("<f4"): np.dtype("<u4"), np.dtype("<f8"): np.dtype("<u8")}
MAX_HEADER = 1 << 16  # a page header (with statistics) larger than this is not one pyarrow wrote


class NotFast(Exception):
    """This file (or column) is not one the page reader proves clean: use the reference path."""


# ---- Thrift compact protocol (only what a PageHeader holds) ----------------------------------
class Truncated(NotFast):
    """The header runs past the bytes given: read more and try again."""


def _varint(b, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        if i >= len(b):
            raise Truncated
        c = b[i]
        i += 1
        out |= (c & 0x7F) << shift
        if c < 0x80:
            return out, i
        shift += 7
        if shift > 63:
            raise NotFast("varint too long")


def _zigzag(n: int) -> int:
    return (n >> 1) ^ -(n & 1)


def read_struct(b, i: int = 0, depth: int = 0) -> tuple[dict[int, object], int]:
    """A Thrift compact struct at ``b[i:]``: (field id -> value, position after it)."""
    if depth > 6:
        raise NotFast("thrift nesting too deep")
    out: dict[int, object] = {}
    last = 0
    while True:
        if i >= len(b):
            raise Truncated
        h = b[i]
        i += 1
        if h == 0:
            return out, i
        kind, delta = h & 0x0F, h >> 4
        if delta:
            fid = last + delta
        else:
            raw, i = _varint(b, i)
            fid = _zigzag(raw)
        last = fid
        out[fid], i = _value(b, i, kind, depth)


def _value(b, i: int, kind: int, depth: int):
    if kind in (1, 2):  # booleans carry their value in the type nibble
        return kind == 1, i
    if kind == 3:
        if i >= len(b):
            raise Truncated
        return b[i], i + 1
    if kind in (4, 5, 6):
        raw, i = _varint(b, i)
        return _zigzag(raw), i
    if kind == 7:
        if i + 8 > len(b):
            raise Truncated
        return struct.unpack_from("<d", b, i)[0], i + 8
    if kind == 8:
        n, i = _varint(b, i)
        if i + n > len(b):
            raise Truncated
        return bytes(b[i:i + n]), i + n
    if kind in (9, 10):
        if i >= len(b):
            raise Truncated
        h = b[i]
        i += 1
        n, elem = h >> 4, h & 0x0F
        if n == 15:
            n, i = _varint(b, i)
        items = []
        for _ in range(n):
            if elem in (1, 2):
                if i >= len(b):
                    raise Truncated
                items.append(b[i] == 1)
                i += 1
            else:
                v, i = _value(b, i, elem, depth + 1)
                items.append(v)
        return items, i
    if kind == 11:
        n, i = _varint(b, i)
        if n == 0:
            return {}, i
        if i >= len(b):
            raise Truncated
        kv = b[i]
        i += 1
        out = {}
        for _ in range(n):
            k, i = _value(b, i, kv >> 4, depth + 1)
            out[k], i = _value(b, i, kv & 0x0F, depth + 1)
        return out, i
    if kind == 12:
        return read_struct(b, i, depth + 1)
    raise NotFast(f"unknown thrift type {kind}")


@dataclass(frozen=True)
class PageHeader:
    kind: int
    uncompressed: int
    compressed: int
    fields: dict  # the page-type struct: DataPageHeader, DictionaryPageHeader or DataPageHeaderV2


def page_header(b) -> tuple[PageHeader, int]:
    """The page header at the start of ``b`` and its length; Truncated if ``b`` is too short."""
    h, n = read_struct(b)
    kind, usize, csize = h.get(1), h.get(2), h.get(3)
    if not (isinstance(kind, int) and isinstance(usize, int) and isinstance(csize, int)):
        raise NotFast("page header without integer type or sizes")
    if usize < 0 or csize < 0:
        raise NotFast("negative page size")
    sub = {DATA_PAGE: 5, INDEX_PAGE: 6, DICTIONARY_PAGE: 7, DATA_PAGE_V2: 8}.get(kind)
    if sub is None:
        raise NotFast(f"page type {kind}")
    fields = h.get(sub) or {}
    if not isinstance(fields, dict):
        raise NotFast(f"page type {kind}: its header is not a struct")
    return PageHeader(kind, usize, csize, fields), n


# ---- one column chunk ------------------------------------------------------------------------
@dataclass(frozen=True)
class ColumnChunk:
    """Where a column chunk lies and what its pages must hold."""

    column: str  # the dataset column (feature) it belongs to
    start: int  # byte offset of its first page in the file
    end: int
    row0: int  # file row of its row group's first row
    num_rows: int
    dim: int  # values per row (1 for a scalar column)
    dtype: np.dtype
    max_def: int
    max_rep: int
    codec: str | None


def column_chunks(meta: pq.FileMetaData, column: str, dim: int, file_size: int) -> list[ColumnChunk]:
    """The chunks of one dataset column, one per row group, in file order; NotFast unless the
    column is a number or a one-level list of numbers (lerobot's vectors) of ``dim`` values."""
    schema = meta.schema.to_arrow_schema()
    if schema.get_field_index(column) < 0:
        raise NotFast(f"{column}: not in the file")
    leaf = sum(_leaves(schema.field(i).type) for i in range(schema.get_field_index(column)))
    typ = schema.field(column).type
    if pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ) or pa.types.is_large_list(typ):
        if pa.types.is_fixed_size_list(typ) and typ.list_size != dim:
            raise NotFast(f"{column}: vectors of {typ.list_size} values")
        typ, want_rep = typ.value_type, 1
    else:
        if dim != 1:
            raise NotFast(f"{column}: scalars where vectors are declared")
        want_rep = 0
    if not (pa.types.is_float32(typ) or pa.types.is_float64(typ) or pa.types.is_int64(typ)):
        raise NotFast(f"{column}: values of type {typ}")
    desc = meta.schema.column(leaf)
    dtype = PHYSICAL.get(desc.physical_type)
    if dtype is None or dtype != np.dtype(typ.to_pandas_dtype()).newbyteorder("<") or \
            desc.max_repetition_level != want_rep:
        raise NotFast(f"{column}: physical type {desc.physical_type}")
    out, row0, previous_end = [], 0, 0
    for g in range(meta.num_row_groups):
        rg = meta.row_group(g)
        c = rg.column(leaf)
        if c.compression not in CODECS:
            raise NotFast(f"{column}: codec {c.compression}")
        start = (
            c.dictionary_page_offset
            if c.has_dictionary_page and c.dictionary_page_offset
            else c.data_page_offset
        )
        end = start + c.total_compressed_size
        if not (4 <= start < end <= file_size - 8) or start < previous_end:
            raise NotFast(f"{column}: chunk outside the file or out of order")
        out.append(ColumnChunk(column, start, end, row0, rg.num_rows, dim, dtype, desc.max_definition_level,
                               desc.max_repetition_level, CODECS[c.compression]))
        row0 += rg.num_rows
        previous_end = end
    return out


def _leaves(typ: pa.DataType) -> int:
    """Parquet leaf columns an arrow type is stored as."""
    if pa.types.is_struct(typ):
        return sum(_leaves(typ.field(i).type) for i in range(typ.num_fields))
    if pa.types.is_map(typ):
        return _leaves(typ.key_type) + _leaves(typ.item_type)
    if pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ) or pa.types.is_large_list(typ):
        return _leaves(typ.value_type)
    return 1


@dataclass
class ChunkDecoder:
    """Turns the pages of one column chunk, in order, into its values; checks as it goes."""

    chunk: ColumnChunk
    values: int = 0  # values decoded so far
    dictionary: np.ndarray | None = None
    carry: np.ndarray = field(default_factory=lambda: np.zeros(0))  # values of a row split by a page
    _codec: pa.Codec | None = None

    def __post_init__(self):
        kernels.load()
        self._codec = pa.Codec(self.chunk.codec) if self.chunk.codec else None
        self.carry = np.zeros(0, self.chunk.dtype)

    def page(self, header: PageHeader, body: memoryview) -> tuple[int, np.ndarray] | None:
        """(first file row, (rows, dim) values) of a data page; None for other pages.

        ``body``: the page's bytes after its header. The values may be a view of a buffer the
        next call reuses: use them before the next page.
        """
        c = self.chunk
        if header.kind == INDEX_PAGE:
            return None
        if header.kind == DICTIONARY_PAGE:
            n = int(header.fields.get(1, -1))
            if header.fields.get(2, PLAIN) not in (PLAIN, PLAIN_DICTIONARY) or n < 0 or self.values:
                raise NotFast(f"{c.column}: dictionary page")
            raw = self._decompress(body, header.uncompressed)
            if len(raw) < n * c.dtype.itemsize:
                raise NotFast(f"{c.column}: short dictionary page")
            self.dictionary = np.frombuffer(raw, c.dtype, n).copy()
            return None
        if header.kind == DATA_PAGE:
            f = header.fields
            n, encoding = int(f.get(1, -1)), f.get(2)
            if n < 0 or (c.max_rep and f.get(4) != RLE) or (c.max_def and f.get(3) != RLE):
                raise NotFast(f"{c.column}: level encoding")
            raw = self._decompress(body, header.uncompressed)
            buf = np.frombuffer(raw, np.uint8)
            pos = 0
            if c.max_rep:
                pos = self._levels(buf, pos, n, c.max_rep, c.dim)
            if c.max_def:
                pos = self._levels(buf, pos, n, c.max_def, 0)
        elif header.kind == DATA_PAGE_V2:
            f = header.fields
            n, nulls, encoding = int(f.get(1, -1)), int(f.get(2, -1)), f.get(4)
            def_len, rep_len = int(f.get(5, -1)), int(f.get(6, -1))
            if n < 0 or nulls != 0 or def_len < 0 or rep_len < 0 or def_len + rep_len > len(body):
                raise NotFast(f"{c.column}: v2 page header")
            levels = np.frombuffer(body, np.uint8, rep_len + def_len)
            if c.max_rep and not kernels.levels_match(levels, 0, rep_len, _width(c.max_rep), n, 0, c.dim,
                                                      self.values):
                raise NotFast(f"{c.column}: a row without exactly {c.dim} values")
            if c.max_def and not kernels.levels_match(
                levels, rep_len, rep_len + def_len, _width(c.max_def), n, c.max_def, 0, 0
            ):
                raise NotFast(f"{c.column}: a null")
            rest = body[rep_len + def_len:]
            if f.get(7, True):
                raw = self._decompress(rest, header.uncompressed - rep_len - def_len)
            else:
                raw = rest
            buf = np.frombuffer(raw, np.uint8)
            pos = 0
        else:
            raise NotFast(f"{c.column}: page type {header.kind}")
        values = self._values(buf, pos, n, encoding)
        first = self.values
        self.values += n
        if self.values > c.num_rows * c.dim:
            raise NotFast(f"{c.column}: more values than rows")
        if self.carry.size or first % c.dim or n % c.dim:  # a page boundary inside a row
            values = np.concatenate([self.carry, values])
            whole = values.size - values.size % c.dim
            self.carry = values[whole:].copy()
            values = values[:whole]
            first -= first % c.dim
        return c.row0 + first // c.dim, values.reshape(-1, c.dim)

    def finish(self) -> None:
        if self.values != self.chunk.num_rows * self.chunk.dim or self.carry.size:
            raise NotFast(f"{self.chunk.column}: {self.values} values for {self.chunk.num_rows} rows")

    # ---- parts of a page ---------------------------------------------------------------------
    def _decompress(self, body, size: int):
        if self._codec is None:
            return body
        try:
            return self._codec.decompress(body, size)
        except (pa.ArrowException, OSError) as exc:
            raise NotFast(f"{self.chunk.column}: {exc}") from exc

    def _levels(self, buf: np.ndarray, pos: int, n: int, max_level: int, period: int) -> int:
        """Check a v1 level block (4-byte length, then the hybrid stream); position after it."""
        if pos + 4 > buf.size:
            raise NotFast(f"{self.chunk.column}: short page")
        size = int.from_bytes(buf[pos:pos + 4].tobytes(), "little")
        stop = pos + 4 + size
        if stop > buf.size:
            raise NotFast(f"{self.chunk.column}: short page")
        ok = (kernels.levels_match(buf, pos + 4, stop, _width(max_level), n, 0, period, self.values) if period
              else kernels.levels_match(buf, pos + 4, stop, _width(max_level), n, max_level, 0, 0))
        if not ok:
            raise NotFast(f"{self.chunk.column}: " + (f"a row without exactly {period} values" if period
                                                       else "a null"))
        return stop

    def _values(self, buf: np.ndarray, pos: int, n: int, encoding) -> np.ndarray:
        dtype = self.chunk.dtype
        if encoding == PLAIN:
            if pos + n * dtype.itemsize > buf.size:
                raise NotFast(f"{self.chunk.column}: short page")
            return buf[pos:pos + n * dtype.itemsize].view(dtype)
        if encoding in (RLE_DICTIONARY, PLAIN_DICTIONARY) and self.dictionary is not None and pos < buf.size:
            out = np.empty(n, dtype)
            if not kernels.dictionary_values(buf, pos + 1, buf.size, int(buf[pos]), n, self.dictionary, out):
                raise NotFast(f"{self.chunk.column}: dictionary indices")
            return out
        raise NotFast(f"{self.chunk.column}: encoding {encoding}")


def _width(max_level: int) -> int:
    return int(max_level).bit_length()
