"""One pass over the frame data: every validity rule, and the train-only statistics.

Each data file is read once (by the caller's ``read``, which also hashes and stages the bytes),
parsed with pyarrow, checked, and its train frames added to the statistics. Every error names
the file, the episode and the frame.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ilgate.errors import DatasetError
from ilgate.release.manifest import NormStats
from ilgate.release.source import FRAME_COLUMNS, INFO, DatasetSource
from ilgate.release.stats import STD_FLOOR, FeatureAccumulator, finish, quantile_stride


@dataclass
class _Seen:
    where: dict[int, str] = field(default_factory=dict)  # episode -> data file holding it
    lengths: dict[int, int] = field(default_factory=dict)


def scan_data(src: DatasetSource, split_of: Mapping[int, str], read: Callable[[str], bytes],
              std_floor: float = STD_FLOOR) -> NormStats:
    """Validate every data file and return statistics over the frames of train episodes."""
    n_train = sum(n for ep, n in src.lengths.items() if split_of.get(ep) == "train")
    stride = quantile_stride(n_train)
    accs = {k: FeatureAccumulator(src.dim(k), stride) for k in src.numeric_features}
    seen = _Seen()
    for rel in src.data_files:
        _scan_file(src, rel, read(rel), split_of, accs, seen)
    for ep, n in sorted(src.lengths.items()):
        if ep not in seen.lengths:
            raise DatasetError(f"empty episode {ep}: listed in meta/episodes but no frames in data/")
        if seen.lengths[ep] != n:
            raise DatasetError(f"episode {ep}: meta/episodes gives length {n} but {seen.where[ep]} "
                               f"holds {seen.lengths[ep]} frames")
    if not any(acc.count for acc in accs.values()):
        raise DatasetError("the train split has no frames")
    return finish(accs, stride, std_floor)


def _scan_file(src: DatasetSource, rel: str, data: bytes, split_of: Mapping[int, str],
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

    # Episodes: contiguous runs, each new to the dataset, frame_index 0..n-1.
    starts = np.concatenate([[0], np.flatnonzero(np.diff(ep)) + 1])  # (R,)
    ends = np.concatenate([starts[1:], [n]])
    for a, b in zip(starts.tolist(), ends.tolist()):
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
    ts = _floats(table, "timestamp", 1, at)[:, 0].astype(np.float64)  # (n,)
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

    # Numeric features: right length, finite; train frames into the statistics. One sum over all
    # rows finds any NaN/Inf (either poisons it), so the exact place is searched only on failure.
    is_train = np.fromiter((split_of.get(e) == "train" for e in ep[starts].tolist()), bool, len(starts))
    train_rows = np.repeat(is_train, ends - starts)  # (n,) bool
    for key, acc in accs.items():
        x = _floats(table, key, src.dim(key), at)  # (n, D)
        if not np.isfinite(np.add.reduce(x, axis=0, dtype=np.float64)).all():
            _check_finite(x, 0, at, key)
        acc.add(x, None if train_rows.all() else train_rows)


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
        raise at.error(f"column {key!r} holds scalars (from {at(0)}); {INFO} declares vectors of length {dim}")
    return arr.to_numpy(zero_copy_only=False).reshape(-1, 1)
