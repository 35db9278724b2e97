"""Reading frames of a frozen release as numpy arrays (per episode, in frame order)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ilgate.errors import DatasetError
from ilgate.release.manifest import ReleaseManifest


def column_array(table: pa.Table, key: str) -> np.ndarray:
    """(n, D) numpy array of a scalar, list or fixed_size_list column (D = 1 for scalars)."""
    arr = table.column(key).combine_chunks()
    if pa.types.is_fixed_size_list(arr.type) or pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        values = arr.flatten().to_numpy(zero_copy_only=False)
        return values.reshape(len(arr), -1)
    return arr.to_numpy(zero_copy_only=False).reshape(-1, 1)


def read_episodes(manifest: ReleaseManifest, root: Path, episodes: Iterable[int],
                  columns: list[str]) -> dict[int, dict[str, np.ndarray]]:
    """episode -> column -> (T, D) array for the given episodes of a release rooted at ``root``."""
    wanted = sorted(set(int(e) for e in episodes))
    out: dict[int, dict[str, list[np.ndarray]]] = {}
    data_files = [f.path for f in manifest.files if f.path.startswith("data/") and f.path.endswith(".parquet")]
    for rel in data_files:
        try:
            table = pq.read_table(root / rel, columns=["episode_index", "frame_index", *columns],
                                  filters=[("episode_index", "in", wanted)])
        except (OSError, pa.ArrowException) as exc:
            raise DatasetError(f"{root / rel}: cannot read frames: {exc}") from exc
        if table.num_rows == 0:
            continue
        ep = table.column("episode_index").to_numpy()
        arrays = {c: column_array(table, c) for c in columns}
        for e in np.unique(ep).tolist():
            rows = ep == e
            for c in columns:
                out.setdefault(e, {}).setdefault(c, []).append(arrays[c][rows])
    missing = [e for e in wanted if e not in out]
    if missing:
        raise DatasetError(f"{root}: release has no frames for episode(s) {', '.join(map(str, missing))}")
    return {e: {c: np.concatenate(parts) for c, parts in cols.items()} for e, cols in sorted(out.items())}
