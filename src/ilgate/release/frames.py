"""The one reader of a release's parquet frames: per episode, in frame order, validated once.

Training, every gate, the window study and the processor's golden batch read frames through
:func:`read_frames`, so they share its guarantees: episodes in ascending ``episode_index``,
each one's rows in ascending ``frame_index`` whatever the order of files and rows on disk;
``frame_index`` runs 0..T-1 with no gap or repeat; every value is finite; every requested
episode is there. A violation is a :class:`DatasetError` naming the episode (and frame).

Why not `LeRobotDataset`: its per-item path indexes a Hugging Face dataset row by row (one
Python call and a torch.stack per key and per sample), which on these 2-core machines costs
more than a small ACT's forward-backward pass. A release is small (tens of thousands of frames
of low-dimensional vectors), so it is read once with pyarrow into contiguous numpy arrays, and
a whole batch of action chunks is gathered with one indexing op (:func:`chunk_indices`, with
lerobot's semantics; `tests/release/test_frames.py` checks it against
`LeRobotDataset(delta_timestamps=...)`).

Only the requested episodes are held, so a policy trained on ``train`` never holds a val or
test frame.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ilgate.errors import DatasetError
from ilgate.release import video

EPISODE_INDEX = "episode_index"
FRAME_INDEX = "frame_index"
TIMESTAMP = "timestamp"


@dataclass(frozen=True)
class EpisodeArrays:
    """Frames of some episodes in memory, keyed by release feature name, episodes contiguous."""

    # name -> (N, D) float32, raw units (D = 1 for a scalar column); a camera: (N, H, W, 3) uint8
    columns: dict[str, np.ndarray]
    starts: np.ndarray  # (E,) int64, first row of each episode
    lengths: np.ndarray  # (E,) int64
    episode_index: np.ndarray  # (E,) int64, the release's episode indices, ascending
    # camera feature -> (N, H, W, 3) uint8 frames, decoded from the release's videos, row-aligned
    images: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.lengths.sum())

    @property
    def row_episode(self) -> np.ndarray:
        """(N,) the release episode index of every row."""
        return np.repeat(self.episode_index, self.lengths)

    def episode(self, episode_index: int) -> dict[str, np.ndarray]:
        """column -> (T, D) rows of one episode, frame t at row t (views, not copies)."""
        hit = np.flatnonzero(self.episode_index == int(episode_index))
        if len(hit) == 0:
            raise DatasetError(
                f"episode {episode_index} was not read (read: {self.episode_index.tolist()[:8]}…)"
            )
        lo = int(self.starts[hit[0]])
        hi = lo + int(self.lengths[hit[0]])
        return {name: arr[lo:hi] for name, arr in self.columns.items()}


def read_frames(root: Path, columns: Sequence[str], episodes: Iterable[int]) -> EpisodeArrays:
    """The listed episodes' ``columns`` from the LeRobotDataset tree at ``root``, validated.

    A column that is a camera (a video feature of ``meta/info.json``) is decoded by
    :mod:`ilgate.release.video` into :attr:`EpisodeArrays.images`, one frame per parquet row."""
    root = Path(root)
    wanted = sorted({int(e) for e in episodes})
    if not wanted:
        raise DatasetError(f"{root}: no episodes asked for")
    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        raise DatasetError(f"{root}: no parquet files under data/")
    columns = list(dict.fromkeys(columns))
    cameras: list[str] = []
    if any(c.startswith("observation.images") for c in columns) or (root / "videos").is_dir():
        meta = video.info(root)
        cameras = [c for c in columns if c in video.video_keys(root, meta)]
    if cameras:
        columns = [c for c in columns if c not in cameras]
        arrays = read_frames(root, [*columns, TIMESTAMP], wanted)
        times = [arrays.episode(int(e))[TIMESTAMP][:, 0] for e in arrays.episode_index]
        eps = arrays.episode_index.tolist()
        images = {key: np.concatenate(video.read_images(root, key, eps, times, meta)) for key in cameras}
        # Cameras are also columns, so a reader that asks for a key by name gets its frames.
        cols = {**{k: v for k, v in arrays.columns.items() if k in columns}, **images}
        return EpisodeArrays(columns=cols, starts=arrays.starts, lengths=arrays.lengths,
                             episode_index=arrays.episode_index, images=images)
    ep_parts, frame_parts = [], []
    col_parts: dict[str, list[np.ndarray]] = {name: [] for name in columns}
    for f in files:
        try:
            table = pq.read_table(f, columns=[EPISODE_INDEX, FRAME_INDEX, *columns],
                                  filters=[(EPISODE_INDEX, "in", wanted)])
        except (OSError, pa.ArrowException) as exc:
            raise DatasetError(f"{f}: cannot read frames: {exc}") from exc
        if table.num_rows == 0:
            continue
        ep_parts.append(table.column(EPISODE_INDEX).to_numpy().astype(np.int64, copy=False))
        frame_parts.append(table.column(FRAME_INDEX).to_numpy().astype(np.int64, copy=False))
        for name in columns:
            col_parts[name].append(_column(table, name, f))
    ep = np.concatenate(ep_parts) if ep_parts else np.zeros(0, np.int64)  # (N,)
    missing = sorted(set(wanted) - set(np.unique(ep).tolist()))
    if missing:
        raise DatasetError(f"{root}: the release has no frames for episode(s) "
                           f"{', '.join(map(str, missing[:8]))}{'…' if len(missing) > 8 else ''}")
    frame = np.concatenate(frame_parts)  # (N,)
    order = np.lexsort((frame, ep))  # (N,) episode-major, frame-minor
    ep, frame = ep[order], frame[order]
    uniq, starts, lengths = np.unique(ep, return_index=True, return_counts=True)  # (E,) each
    _check_frame_index(root, ep, frame, starts, lengths)
    cols = {name: np.ascontiguousarray(np.concatenate(parts)[order]) for name, parts in col_parts.items()}
    for name, arr in cols.items():
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if len(bad):
            raise DatasetError(f"{root}: episode {ep[bad[0]]} frame {frame[bad[0]]}: column {name!r} holds "
                               f"NaN or Inf ({len(bad)} frame(s) in all)")
    return EpisodeArrays(columns=cols, starts=starts.astype(np.int64), lengths=lengths.astype(np.int64),
                         episode_index=uniq.astype(np.int64))


def _check_frame_index(root: Path, ep: np.ndarray, frame: np.ndarray, starts: np.ndarray,
                       lengths: np.ndarray) -> None:
    """Refuse an episode whose sorted frame_index is not exactly 0..T-1 (chunks would skip time)."""
    expected = np.arange(len(ep)) - np.repeat(starts, lengths)  # (N,) position within the episode
    bad = np.flatnonzero(frame != expected)
    if not len(bad):
        return
    row = int(bad[0])
    t, got = int(expected[row]), int(frame[row])
    why = (f"frame {t} is missing" if got > t else
           f"frame_index {got} is negative" if got < 0 else f"frame {got} appears more than once")
    raise DatasetError(
        f"{root}: episode {ep[row]}: frame_index must run 0..T-1 without gaps or repeats; {why}"
    )


def _column(table: pa.Table, name: str, source: Path) -> np.ndarray:
    """(n, D) float32 of a scalar, list or fixed_size_list column (D = 1 for a scalar)."""
    col = table.column(name).combine_chunks()
    if (
        pa.types.is_fixed_size_list(col.type)
        or pa.types.is_list(col.type)
        or pa.types.is_large_list(col.type)
    ):
        if not pa.types.is_fixed_size_list(col.type):
            widths = np.unique(col.value_lengths().to_numpy(zero_copy_only=False))
            if len(widths) > 1:
                raise DatasetError(f"{source}: column {name!r} holds vectors of several lengths "
                                   f"{widths.tolist()[:8]}")
        flat = col.flatten().to_numpy(zero_copy_only=False)
        return flat.astype(np.float32, copy=False).reshape(len(col), -1)
    return col.to_numpy(zero_copy_only=False).astype(np.float32, copy=False).reshape(-1, 1)


def chunk_indices(starts: np.ndarray, lengths: np.ndarray, chunk_size: int,
                  first: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rows of every frame's chunk and its padding flags (lerobot's delta_timestamps rule).

    starts, lengths: (E,) of an :class:`EpisodeArrays`. The chunk of frame t is rows
    t+first .. t+first+chunk_size-1 (``first`` < 0 reaches into the past: lerobot's delta indices
    ``range(first, first + chunk_size)``). Returns index (N, K): each row clamped to the frame's
    episode (before its start the first row repeats, past its end the last), and is_pad (N, K):
    True where the row lies outside the episode.
    """
    episode = np.repeat(np.arange(len(lengths)), lengths)  # (N,)
    row = np.arange(int(lengths.sum()))  # (N,)
    start = starts[episode][:, None]  # (N, 1)
    last = (starts + lengths - 1)[episode][:, None]  # (N, 1)
    wanted = row[:, None] + first + np.arange(chunk_size)[None, :]  # (N, K)
    return np.clip(wanted, start, last), (wanted < start) | (wanted > last)
