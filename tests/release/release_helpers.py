"""Helpers for the release tests: store snapshots and corrupting parquet files with pyarrow."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

DATA = "data/chunk-000/file-000.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"


def snapshot(ws) -> dict[str, str]:
    """Every path under manifests/ and the store, with file digests: 'exactly as they were'."""
    out = {}
    for base in (ws.manifests, ws.store):
        if not base.exists():
            continue
        for path in sorted(base.rglob("*")):
            key = str(path.relative_to(ws.root))
            out[key] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "dir"
    return out


def rewrite(path: Path, change: Callable[[pa.Table], pa.Table]) -> None:
    """Rewrite a parquet file through `change`, keeping lerobot's schema metadata."""
    table = pq.read_table(path)
    new = change(table)
    new = new.replace_schema_metadata(table.schema.metadata)
    pq.write_table(new, path)


def vectors(table: pa.Table, key: str) -> np.ndarray:
    arr = table.column(key).combine_chunks()
    return arr.flatten().to_numpy().reshape(len(arr), -1).copy()


def set_column(table: pa.Table, key: str, array: pa.Array) -> pa.Table:
    i = table.column_names.index(key)
    return table.set_column(i, pa.field(key, array.type), array)


def fixed(values: np.ndarray) -> pa.Array:
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1).astype(np.float32)), values.shape[1])


def row_of(table: pa.Table, episode: int, frame: int) -> int:
    ep = table.column("episode_index").to_numpy()
    fi = table.column("frame_index").to_numpy()
    return int(np.flatnonzero((ep == episode) & (fi == frame))[0])


def set_value(path: Path, key: str, episode: int, frame: int, component: int, value: float) -> None:
    def change(t: pa.Table) -> pa.Table:
        x = vectors(t, key)
        x[row_of(t, episode, frame), component] = value
        return set_column(t, key, fixed(x))

    rewrite(path, change)


def edit_json(path: Path, change: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, indent=2))
