"""The one frames reader: episode and frame order whatever the files hold, validation once,
and lerobot's delta_timestamps semantics for action chunks."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ilgate.errors import DatasetError
from ilgate.release.frames import EpisodeArrays, chunk_indices, read_frames

LENGTHS = {0: 4, 1: 6, 2: 3, 5: 2}  # episode -> T; 3 and 4 do not exist


def _value(e: int, t: int) -> list[float]:
    return [10.0 * e + t, -1.0 * t, 0.5]


def _table(rows: list[tuple[int, int]], action=None) -> pa.Table:
    values = np.asarray([_value(e, t) for e, t in rows], np.float32)  # (n, 3)
    return pa.table(
        {
            "episode_index": pa.array([e for e, _ in rows], pa.int64()),
            "frame_index": pa.array([t for _, t in rows], pa.int64()),
            "action": action
            if action is not None
            else pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), 3),
            "phase": pa.array([t // 2 for _, t in rows], pa.int64()),
            "observation.state": pa.array([v[:2] for v in values.tolist()], pa.list_(pa.float32())),
        }
    )


def _write(root: Path, rows: list[tuple[int, int]], n_files: int = 2, seed: int = 0) -> Path:
    """``rows`` shuffled and spread over ``n_files`` parquet files (an episode may span two)."""
    order = np.random.default_rng(seed).permutation(len(rows))
    shuffled = [rows[i] for i in order]
    for i, part in enumerate(np.array_split(np.arange(len(shuffled)), n_files)):
        folder = root / "data" / f"chunk-{i:03d}"
        folder.mkdir(parents=True, exist_ok=True)
        pq.write_table(_table([shuffled[j] for j in part]), folder / "file-000.parquet")
    return root


def _all_rows() -> list[tuple[int, int]]:
    return [(e, t) for e, n in LENGTHS.items() for t in range(n)]


def test_shuffled_files_and_rows_come_back_in_episode_then_frame_order(tmp_path):
    root = _write(tmp_path, _all_rows(), n_files=3)
    data = read_frames(root, ["action", "phase", "observation.state"], [5, 1, 0, 1])
    assert isinstance(data, EpisodeArrays)
    assert data.episode_index.tolist() == [0, 1, 5]
    assert data.lengths.tolist() == [4, 6, 2] and data.starts.tolist() == [0, 4, 10] and len(data) == 12
    expected = [(e, t) for e in (0, 1, 5) for t in range(LENGTHS[e])]
    assert data.columns["action"].tolist() == [_value(e, t) for e, t in expected]
    assert data.row_episode.tolist() == [e for e, _ in expected]
    for name, width in (("action", 3), ("phase", 1), ("observation.state", 2)):
        assert data.columns[name].dtype == np.float32 and data.columns[name].shape == (12, width)
        assert data.columns[name].flags["C_CONTIGUOUS"]
    one = data.episode(1)
    assert one["phase"][:, 0].tolist() == [0, 0, 1, 1, 2, 2]
    assert one["action"][:, 0].tolist() == [10, 11, 12, 13, 14, 15]
    with pytest.raises(DatasetError, match="episode 2 was not read"):
        data.episode(2)


def test_only_the_requested_episodes_are_read_and_checked(tmp_path):
    rows = [r for r in _all_rows() if r != (2, 1)]  # episode 2 has a gap, but it is not asked for
    data = read_frames(_write(tmp_path, rows), ["action"], [0, 5])
    assert data.episode_index.tolist() == [0, 5] and len(data) == 6


def test_a_missing_episode_is_named(tmp_path):
    with pytest.raises(DatasetError, match=r"no frames for episode\(s\) 3, 999"):
        read_frames(_write(tmp_path, _all_rows()), ["action"], [0, 3, 999])


def test_a_gap_in_frame_index_is_refused_naming_the_episode(tmp_path):
    rows = [r for r in _all_rows() if r != (1, 2)]
    with pytest.raises(
        DatasetError, match=r"episode 1: frame_index must run 0\.\.T-1 .*; frame 2 is missing"
    ):
        read_frames(_write(tmp_path, rows), ["action"], [0, 1])


def test_a_repeated_or_late_first_frame_is_refused(tmp_path):
    repeated = [*_all_rows(), (2, 1)]
    with pytest.raises(DatasetError, match="episode 2: .*frame 1 appears more than once"):
        read_frames(_write(tmp_path / "a", repeated), ["action"], [2])
    late = [r for r in _all_rows() if r != (5, 0)]
    with pytest.raises(DatasetError, match="episode 5: .*frame 0 is missing"):
        read_frames(_write(tmp_path / "b", late), ["action"], [5])


def test_a_nan_is_refused_naming_episode_frame_and_column(tmp_path):
    rows = _all_rows()
    values = np.asarray([_value(e, t) for e, t in rows], np.float32)
    values[rows.index((1, 3)), 2] = np.nan
    (tmp_path / "data").mkdir()
    table = _table(rows, action=pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), 3))
    pq.write_table(table, tmp_path / "data" / "file-000.parquet")
    with pytest.raises(DatasetError, match=r"episode 1 frame 3: column 'action' holds NaN or Inf"):
        read_frames(tmp_path, ["phase", "action"], [0, 1])
    assert len(read_frames(tmp_path, ["action"], [0, 2])) == 7  # other episodes are still readable


def test_vectors_of_several_lengths_are_refused(tmp_path):
    rows = [(0, 0), (0, 1)]
    (tmp_path / "data").mkdir()
    table = _table(rows).set_column(
        4, "observation.state", pa.array([[1.0, 2.0], [3.0]], pa.list_(pa.float32()))
    )
    pq.write_table(table, tmp_path / "data" / "file-000.parquet")
    with pytest.raises(DatasetError, match="'observation.state' holds vectors of several lengths"):
        read_frames(tmp_path, ["observation.state"], [0])


def test_unreadable_files_and_columns_are_dataset_errors(tmp_path):
    with pytest.raises(DatasetError, match="no parquet files"):
        read_frames(tmp_path, ["action"], [0])
    root = _write(tmp_path, _all_rows(), n_files=1)
    with pytest.raises(DatasetError, match="cannot read frames"):
        read_frames(root, ["no.such.column"], [0])
    (root / "data" / "chunk-000" / "file-000.parquet").write_bytes(b"not parquet")
    with pytest.raises(DatasetError, match="cannot read frames"):
        read_frames(root, ["action"], [0])


def test_chunk_indices_pad_past_the_episode_end():
    index, pad = chunk_indices(np.array([0, 3]), np.array([3, 2]), 3)
    assert index.tolist() == [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 4], [4, 4, 4]]
    assert pad.tolist() == [[False] * 3, [False, False, True], [False, True, True],
                            [False, False, True], [False, True, True]]


def test_chunk_indices_reach_back_before_the_episode_start():
    """Diffusion's windows start in the past (first < 0): the first row repeats and is padding."""
    index, pad = chunk_indices(np.array([0, 3]), np.array([3, 2]), 4, first=-1)
    assert index.tolist() == [[0, 0, 1, 2], [0, 1, 2, 2], [1, 2, 2, 2], [3, 3, 4, 4], [3, 4, 4, 4]]
    assert pad.tolist() == [[True, False, False, False], [False, False, False, True],
                            [False, False, True, True], [True, False, False, True],
                            [False, False, True, True]]


# (first, size): ACT's action chunks (first 0), and Diffusion Policy's observation window
# (range(1 - H_o, 1)) and action window (range(1 - H_o, 1 - H_o + horizon)) for H_o = 2 and 3.
@pytest.mark.parametrize("first, chunk_size", [(0, 1), (0, 10), (-1, 16), (-2, 3)])
def test_chunks_equal_lerobot_delta_timestamps(ilgate_source, tmp_path, first, chunk_size):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    copy = Path(shutil.copytree(ilgate_source, tmp_path / "copy"))  # lerobot may write caches beside the data
    fps = json.loads((copy / "meta" / "info.json").read_text())["fps"]
    deltas = [(first + i) / fps for i in range(chunk_size)]
    ds = LeRobotDataset("local/release", root=copy,
                        delta_timestamps={"action": deltas, "observation.state": deltas})
    data = read_frames(copy, ["action", "observation.state"], range(ds.meta.total_episodes))
    index, is_pad = chunk_indices(data.starts, data.lengths, chunk_size, first)
    assert len(ds) == len(data)
    for key in ("action", "observation.state"):
        ours = data.columns[key][index]  # (N, K, D)
        for i in range(len(ds)):
            item = ds[i]
            assert np.array_equal(item[key].numpy(), ours[i]), (key, i)
            assert np.array_equal(item[f"{key}_is_pad"].numpy(), is_pad[i]), (key, i)
    assert is_pad.any() == (chunk_size > 1)
