"""The video reader (ilgate.release.video via read_frames) on a real camera collection: frozen
video files are hashed and verified, and a damaged video or a parquet that disagrees with it
is one DatasetError naming the file, the episode and the frame. Every damage is done to a copy
(the shared collection is tests/camera_data.py's, made once a session)."""

from __future__ import annotations

import hashlib
import re

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from release_helpers import edit_json, rewrite, set_column
from tests.camera_data import DATA, EPISODES, EPISODES_META, HORIZON, KEY, SIZE, SPLIT, VIDEO, copy_dataset

from ilgate.errors import DatasetError
from ilgate.release.frames import read_frames
from ilgate.release.freeze import FreezeOptions, freeze_dataset, verify_release
from ilgate.workspace import init_workspace

pytestmark = pytest.mark.sim
FRAME_S = 0.05  # 20 fps


@pytest.fixture
def copy(camera_dataset, tmp_path):
    return copy_dataset(camera_dataset, tmp_path / "copy")


@pytest.fixture(scope="module")
def decoded(camera_dataset):
    """Every frame of the shared collection as ilgate's reader decodes it: (N, H, W, 3) uint8."""
    return read_frames(camera_dataset.root, [KEY], range(EPISODES)).columns[KEY]


def _error(root, episodes=range(EPISODES)) -> str:
    with pytest.raises(DatasetError) as e:
        read_frames(root, [KEY, "observation.state"], episodes)
    return str(e.value)


# ---- freeze and verify ---------------------------------------------------------------------------
def test_video_files_are_frozen_hashed_and_verified(camera_dataset, tmp_path):
    ws = init_workspace(tmp_path / "ws")
    release = freeze_dataset(ws, camera_dataset.root, FreezeOptions(split=SPLIT))
    files = {f.path: f for f in release.files}
    assert VIDEO in files
    source = camera_dataset.root / VIDEO
    assert files[VIDEO].sha256 == hashlib.sha256(source.read_bytes()).hexdigest()
    assert files[VIDEO].size == source.stat().st_size
    assert release.schema_[KEY].dtype == "video" and tuple(release.schema_[KEY].shape) == (SIZE, SIZE, 3)
    assert [c.key for c in release.task_card.cameras] == [KEY]
    assert verify_release(ws, release.release_id) == []
    root = ws.release_dir(release.release_id)
    # The release's frames decode to the source's.
    ours = read_frames(root, [KEY], [1]).columns[KEY]
    assert np.array_equal(ours, read_frames(camera_dataset.root, [KEY], [1]).columns[KEY])

    target = root / VIDEO
    blob = bytearray(target.read_bytes())
    blob[len(blob) // 2] ^= 0x01
    target.chmod(0o644)
    target.unlink()  # the tree is hard links into the object store: break the link, then write
    target.write_bytes(bytes(blob))
    problems = verify_release(ws, release.release_id)
    assert len(problems) == 1 and problems[0].startswith(f"changed: {VIDEO} (sha256 "), problems
    assert source.read_bytes() != bytes(blob)  # the source was never touched


# ---- reading -------------------------------------------------------------------------------------
def test_one_episode_alone_decodes_as_in_the_whole_read(camera_dataset, decoded):
    """Episode 1 starts mid-file (from_timestamp 0.8 s): seeking to it gives the frames a read of
    every episode gives, and the rows line up with the parquet's frame order."""
    alone = read_frames(camera_dataset.root, [KEY, "observation.state"], [1])
    assert alone.episode_index.tolist() == [1] and alone.lengths.tolist() == [HORIZON]
    assert np.array_equal(alone.columns[KEY], decoded[HORIZON:2 * HORIZON])
    assert alone.columns["observation.state"].shape == (HORIZON, 21)
    both = read_frames(camera_dataset.root, [KEY], [2, 0])
    assert np.array_equal(both.episode(2)[KEY], decoded[2 * HORIZON:])
    assert np.array_equal(both.episode(0)[KEY], decoded[:HORIZON])
    # Consecutive episodes' frames differ (a reader that ignored from_timestamp would repeat ep 0).
    assert np.abs(decoded[HORIZON].astype(int) - decoded[0]).mean() > 1


# ---- bad input ----------------------------------------------------------------------------------
def test_truncated_video_names_file_episode_and_frame(copy):
    path = copy / VIDEO
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    # The mp4 index sits before the frames: the file opens, and decoding fails where the bytes stop
    # (measured: episode 1 frame 3, codec libdav1d), or the frames run out.
    msg = _error(copy)
    assert msg.startswith(f"{path}: episode "), msg
    assert re.match(r"episode [12] frame \d+: (cannot decode the video \(pyav, codec \w+\): |the video ends "
                    r"after \d+ of the episode's 16 frames)", msg.removeprefix(f"{path}: ")), msg
    assert _error(copy, [2]).startswith(f"{path}: episode 2 frame 0: "), msg


def test_missing_video_file(copy):
    (copy / VIDEO).unlink()
    assert _error(copy, [1]) == f"{copy / VIDEO}: episode 1: the video file is missing"


def test_parquet_timestamps_half_a_frame_off(copy):
    def shift(t: pa.Table) -> pa.Table:
        ts = t.column("timestamp").to_numpy().copy()
        ep = t.column("episode_index").to_numpy()
        ts[ep == 1] += FRAME_S / 2
        return set_column(t, "timestamp", pa.array(ts, t.schema.field("timestamp").type))

    rewrite(copy / DATA, shift)
    msg = _error(copy)
    assert msg.startswith(f"{copy / VIDEO}: episode 1 frame 0: no video frame at 0.8250 s"), msg
    assert "the video's timestamps disagree with the parquet rows" in msg
    assert read_frames(copy, [KEY], [0, 2]).columns[KEY].shape == (2 * HORIZON, SIZE, SIZE, 3)  # others fine


def test_episode_from_timestamp_half_a_frame_off(copy):
    col = f"videos/{KEY}/from_timestamp"

    def shift(t: pa.Table) -> pa.Table:
        ep = t.column("episode_index").to_numpy()
        x = t.column(col).to_numpy().copy()
        x[ep == 2] += FRAME_S / 2
        return set_column(t, col, pa.array(x, t.schema.field(col).type))

    rewrite(copy / EPISODES_META, shift)
    msg = _error(copy, [2])
    assert msg.startswith(f"{copy / VIDEO}: episode 2 frame 0: no video frame at 1.6250 s"), msg
    assert "timestamps disagree" in msg


def _extra_row(copy, episode: int) -> None:
    """One more parquet row for ``episode``, a frame after its last (its video has no such frame)."""
    def add(t: pa.Table) -> pa.Table:
        ep = t.column("episode_index").to_numpy()
        last = int(np.flatnonzero(ep == episode)[-1])
        row = t.slice(last, 1)
        row = set_column(row, "frame_index", pc.add(row.column("frame_index"), 1).combine_chunks())
        ts = pc.add(row.column("timestamp"), pa.scalar(FRAME_S, row.schema.field("timestamp").type))
        row = set_column(row, "timestamp", ts.combine_chunks())
        return pa.concat_tables([t.slice(0, last + 1), row, t.slice(last + 1)])

    rewrite(copy / DATA, add)


def test_more_rows_than_frames_in_the_last_episode_of_the_file(copy):
    _extra_row(copy, 2)
    assert read_frames(copy, ["observation.state"], [2]).lengths.tolist() == [HORIZON + 1]
    msg = _error(copy, [2])
    assert msg.startswith(f"{copy / VIDEO}: episode 2 frame {HORIZON}: the video ends after {HORIZON} of "
                          f"the episode's {HORIZON + 1} frames"), msg


def test_more_rows_than_frames_in_an_episode_followed_by_another(copy):
    """Episode 0's video ends where episode 1's begins, in the same file: its extra row must not be
    given episode 1's first frame."""
    _extra_row(copy, 0)
    msg = _error(copy, [0])
    assert msg.startswith(f"{copy / VIDEO}: episode 0 frame {HORIZON}: the video ends after {HORIZON} of "
                          f"the episode's {HORIZON + 1} frames"), msg


def test_feature_shape_disagreeing_with_the_video(copy):
    def small(info: dict) -> None:
        info["features"][KEY]["shape"] = [SIZE // 2, SIZE // 2, 3]

    edit_json(copy / "meta/info.json", small)
    msg = _error(copy, [0])
    assert msg == (f"{copy / VIDEO}: episode 0 frame 0: the video frame is ({SIZE}, {SIZE}, 3), the feature "
                   f"says ({SIZE // 2}, {SIZE // 2}, 3)")


def test_not_a_video_file(copy):
    (copy / VIDEO).write_bytes(b"not an mp4 at all" * 64)
    msg = _error(copy, [0])
    assert msg.startswith(f"{copy / VIDEO}: episode 0: cannot open the video (pyav): "), msg
