"""The release's frames in memory, and action-chunk targets built the way lerobot builds them.

Why not `LeRobotDataset` with `delta_timestamps`: its per-item path indexes a Hugging Face
dataset row by row (one Python call and a torch.stack per key and per sample), which on these
2-core machines costs more than a small ACT's forward-backward pass. A release is small (tens
of thousands of frames of low-dimensional vectors), so ilgate reads its parquet once with
pyarrow and gathers a whole batch of chunks with one indexing op. The semantics are lerobot's
(`DatasetReader._get_query_indices`): the chunk of frame t is actions t..t+K-1, indices past the
episode's last frame are clamped to it (the last action repeats) and flagged in `action_is_pad`.
`tests/train/test_data.py` checks equality with `LeRobotDataset(delta_timestamps=...)`.

Only the requested split's episodes are read into a split's arrays, so a policy trained on
`train` never holds a val or test frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch

from ilgate.errors import DatasetError
from ilgate.policies.base import EpisodeArrays


def _column(table: pa.Table, name: str) -> np.ndarray:
    """A (N, D) float32 array from a fixed_size_list (or scalar) column."""
    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        width = col.type.list_size
        flat = col.flatten().to_numpy(zero_copy_only=False)
        return flat.astype(np.float32, copy=False).reshape(-1, width)
    if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        return np.asarray(col.to_pylist(), dtype=np.float32)
    return col.to_numpy(zero_copy_only=False).astype(np.float32).reshape(-1, 1)


def read_frames(root: Path, columns: list[str], episodes: list[int]) -> EpisodeArrays:
    """The listed episodes' frames (ordered by episode, then frame) from a LeRobotDataset root."""
    files = sorted((Path(root) / "data").rglob("*.parquet"))
    if not files:
        raise DatasetError(f"no parquet files under {Path(root) / 'data'}")
    wanted = pa.array(sorted(set(int(e) for e in episodes)), type=pa.int64())
    parts = []
    for f in files:
        t = pq.read_table(f, columns=[*columns, "episode_index", "frame_index"])
        parts.append(t.filter(pc.is_in(t.column("episode_index"), value_set=wanted)))
    table = pa.concat_tables(parts)
    if table.num_rows == 0:
        raise DatasetError(f"none of episodes {sorted(set(episodes))[:8]}… have frames under {root}")
    ep = table.column("episode_index").to_numpy()
    frame = table.column("frame_index").to_numpy()
    order = np.lexsort((frame, ep))  # (N,) episode-major, frame-minor
    ep, frame = ep[order], frame[order]
    cols = {name: np.ascontiguousarray(_column(table, name)[order]) for name in columns}
    uniq, starts, lengths = np.unique(ep, return_index=True, return_counts=True)
    # Frames of an episode must be 0..T-1 with none missing, or chunks would skip time.
    expected = np.arange(len(ep)) - np.repeat(starts, lengths)
    if not np.array_equal(frame, expected):
        raise DatasetError(f"frame_index is not 0..T-1 within every episode under {root}")
    missing = sorted(set(int(e) for e in episodes) - set(int(u) for u in uniq))
    if missing:
        raise DatasetError(f"episodes {missing[:8]} have no frames under {root}")
    for name, arr in cols.items():
        if not np.isfinite(arr).all():
            raise DatasetError(f"column {name!r} holds NaN/Inf under {root}")
    return EpisodeArrays(columns=cols, starts=starts.astype(np.int64), lengths=lengths.astype(np.int64),
                         episode_index=uniq.astype(np.int64))


def chunk_indices(starts: np.ndarray, lengths: np.ndarray, chunk_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of every frame's action chunk and its padding flags (lerobot's delta_timestamps rule).

    Returns index (N, K): row of action t+j clamped to the episode's last row, and
    is_pad (N, K): True where t+j lies past the episode's end.
    """
    episode = np.repeat(np.arange(len(lengths)), lengths)  # (N,)
    row = np.arange(int(lengths.sum()))  # (N,)
    last = (starts + lengths - 1)[episode]  # (N,)
    wanted = row[:, None] + np.arange(chunk_size)[None, :]  # (N, K)
    return np.minimum(wanted, last[:, None]), wanted > last[:, None]


class EpochSampler:
    """Seeded, stateless sampler: the batch of step s depends only on (seed, s).

    Each epoch is a fresh permutation of the split's frames drawn from numpy's SeedSequence
    [seed, epoch]; the last incomplete batch of an epoch is dropped. Being a function of the step,
    it needs no state to resume.
    """

    def __init__(self, n: int, batch_size: int, seed: int):
        if n < 1:
            raise DatasetError("the train split has no frames")
        self.n, self.seed = n, seed
        self.batch_size = min(batch_size, n)
        self.per_epoch = n // self.batch_size
        self._epoch, self._perm = -1, np.empty(0, dtype=np.int64)

    def indices(self, step: int) -> torch.Tensor:
        epoch, pos = divmod(step, self.per_epoch)
        if epoch != self._epoch:
            self._perm = np.random.default_rng([self.seed, epoch]).permutation(self.n)
            self._epoch = epoch
        return torch.from_numpy(self._perm[pos * self.batch_size:(pos + 1) * self.batch_size])  # (B,)


def evenly_spaced(n: int, at_most: int) -> torch.Tensor:
    """A fixed, spread-out subset of range(n) (the validation frames)."""
    if n <= at_most:
        return torch.arange(n)
    return torch.from_numpy(np.linspace(0, n - 1, at_most).round().astype(np.int64))
