"""In-memory frames and action chunks: lerobot's delta_timestamps semantics, train split only."""

import shutil

import numpy as np
import pytest
import torch

from ilgate.errors import DatasetError
from ilgate.release.freeze import load_release
from ilgate.train.data import EpochSampler, chunk_indices, evenly_spaced, read_frames


@pytest.mark.parametrize("chunk_size", [1, 4, 10])
def test_chunks_equal_lerobot_delta_timestamps(tiny_release, tmp_path, chunk_size):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    release, root = load_release(tiny_release.ws, tiny_release.release_id)
    copy = tmp_path / "copy"  # lerobot may write caches beside the data; keep the release untouched
    shutil.copytree(root, copy)
    fps = release.task_card.fps
    ds = LeRobotDataset("local/release", root=copy, delta_timestamps={"action": [i / fps for i in range(chunk_size)]})
    episodes = [e.episode_index for e in release.episodes]
    data = read_frames(copy, ["action"], episodes)
    index, is_pad = chunk_indices(data.starts, data.lengths, chunk_size)
    ours = data.columns["action"][index]  # (N, K, A)
    assert len(ds) == len(data)
    for i in range(len(ds)):
        item = ds[i]
        assert np.array_equal(item["action"].numpy(), ours[i]), i
        assert np.array_equal(item["action_is_pad"].numpy(), is_pad[i]), i
    assert is_pad.any() == (chunk_size > 1)


def test_read_frames_holds_only_the_requested_episodes(tiny_release):
    release, root = load_release(tiny_release.ws, tiny_release.release_id)
    train = release.split_episodes("train")
    data = read_frames(root, ["observation.state", "action"], train)
    assert data.episode_index.tolist() == sorted(train)
    assert data.lengths.tolist() == [release.episode(e).length for e in sorted(train)]
    with pytest.raises(DatasetError, match="no frames"):
        read_frames(root, ["action"], [*train, 999])


def test_chunk_indices_pad_past_the_episode_end():
    index, pad = chunk_indices(np.array([0, 3]), np.array([3, 2]), 3)
    assert index.tolist() == [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 4], [4, 4, 4]]
    assert pad.tolist() == [[False] * 3, [False, False, True], [False, True, True],
                            [False, False, True], [False, True, True]]


def test_sampler_is_a_function_of_seed_and_step():
    a, b = EpochSampler(50, 8, seed=3), EpochSampler(50, 8, seed=3)
    steps = [0, 1, 5, 6, 7, 20, 3]  # out of order, across epochs: no hidden state
    assert all(torch.equal(a.indices(s), b.indices(s)) for s in steps)
    epoch0 = torch.cat([a.indices(s) for s in range(a.per_epoch)])
    assert len(set(epoch0.tolist())) == len(epoch0) == 48  # a permutation, last partial batch dropped
    assert not torch.equal(EpochSampler(50, 8, seed=4).indices(0), a.indices(0))


def test_evenly_spaced():
    assert evenly_spaced(5, 10).tolist() == [0, 1, 2, 3, 4]
    assert evenly_spaced(101, 3).tolist() == [0, 50, 100]
