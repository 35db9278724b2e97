"""The processor with a camera observation key: per-channel statistics over a seeded sample of
train frames, checked against frames decoded independently (PyAV directly, not ilgate's
reader), the golden batch with decoded frames, and verify catching an edited statistic.
The release is the shared tiny camera collection (tests/camera_data.py), train episodes 0, 2."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from ilgate.errors import ConfigError, DatasetError
from ilgate.processor import (
    IMAGE_STD_FLOOR,
    ProcessorConfig,
    _image_stats_of,
    _same_image_stats,
    freeze_processor,
    image_statistics,
    lerobot_normalization_mapping,
    lerobot_stats,
    normalize_image,
    processor_id_for,
    verify_processor,
)
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.sim.tasks import STATE_KEY
from ilgate.workspace import init_workspace
from tests.camera_data import EPISODES_META, HORIZON, KEY, SIZE, SPLIT, TEST, TRAIN, VIDEO, copy_dataset

pytestmark = pytest.mark.sim
FRAMES, SEED = 8, 3  # sampled frames of 2 x 16 train frames, so the sample is a real choice
CONFIG = ProcessorConfig(observation_keys=[STATE_KEY, KEY], image_stats_frames=FRAMES, image_stats_seed=SEED)


@pytest.fixture(scope="module")
def frozen(camera_dataset, tmp_path_factory):
    ws = init_workspace(tmp_path_factory.mktemp("procimg") / "ws")
    release = freeze_dataset(ws, camera_dataset.root, FreezeOptions(split=SPLIT))
    proc = freeze_processor(ws, release.release_id, CONFIG)
    return ws, release, proc


@pytest.fixture(scope="module")
def independent(frozen):
    """(episode, frame) -> (H, W, 3) uint8, decoded with PyAV straight from the release's mp4 and
    placed by meta/episodes' from_timestamp and the frame period: no ilgate reading code involved."""
    import av

    ws, release, _ = frozen
    root = ws.release_dir(release.release_id)
    meta = pq.read_table(root / EPISODES_META).to_pylist()
    start = {int(r["episode_index"]): float(r[f"videos/{KEY}/from_timestamp"]) for r in meta}
    by_ms = {}
    with av.open(str(root / VIDEO)) as container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            by_ms[round(float(frame.pts * stream.time_base) * 1000)] = frame.to_ndarray(format="rgb24")
    fps = release.task_card.fps
    return {(ep, t): by_ms[round((start[ep] + t / fps) * 1000)] for ep in start for t in range(HORIZON)}


def test_split_is_as_planned(frozen):
    _, release, _ = frozen
    assert release.split_episodes("train") == TRAIN and release.split_episodes("test") == TEST


def test_image_stats_sample_train_frames_only(frozen):
    ws, release, proc = frozen
    assert proc.observation_keys == [STATE_KEY, KEY] and proc.image_keys == [KEY]
    assert list(proc.image_stats) == [KEY] and KEY not in proc.normalization and KEY not in proc.stats
    st = proc.image_stats[KEY]
    assert st.shape == [SIZE, SIZE, 3] and st.seed == SEED and st.backend == "pyav"
    sample = [tuple(x) for x in st.sample]
    assert len(sample) == FRAMES == len(set(sample)) and sample == sorted(sample)
    train = set(release.split_episodes("train"))
    assert {ep for ep, _ in sample} <= train and all(0 <= t < HORIZON for _, t in sample)


def test_image_stats_equal_numpy_over_independently_decoded_sample(frozen, independent):
    _, _, proc = frozen
    st = proc.image_stats[KEY]
    frames = np.stack([independent[tuple(x)] for x in st.sample])  # (S, H, W, 3) uint8
    x = frames.reshape(-1, 3).astype(np.float64) / 255.0  # (S*H*W, 3)
    np.testing.assert_allclose(st.mean, x.mean(0), rtol=0, atol=1e-6)
    np.testing.assert_allclose(st.std, np.maximum(x.std(0), IMAGE_STD_FLOOR), rtol=0, atol=1e-6)
    np.testing.assert_allclose(st.min, x.min(0), rtol=0, atol=1e-6)
    np.testing.assert_allclose(st.max, x.max(0), rtol=0, atol=1e-6)
    assert all(s > 0.01 for s in st.std)  # a real image, not a flat one
    # Over every frame (test episode included) the mean is another number: the sample matters.
    everything = np.stack(list(independent.values())).reshape(-1, 3).astype(np.float64) / 255.0
    assert np.abs(everything.mean(0) - np.asarray(st.mean)).max() > 1e-4


def test_same_seed_same_sample_other_seed_other_sample(frozen):
    ws, release, proc = frozen
    root = ws.release_dir(release.release_id)
    train = release.split_episodes("train")
    lengths = {ep: release.episode(ep).length for ep in train}
    again = image_statistics(root, KEY, train, lengths, FRAMES, SEED)
    assert again.sample == proc.image_stats[KEY].sample and _same_image_stats(again, proc.image_stats[KEY])
    other = image_statistics(root, KEY, train, lengths, FRAMES, SEED + 1)
    assert other.sample != proc.image_stats[KEY].sample and other.seed == SEED + 1
    assert {ep for ep, _ in other.sample} <= set(train)
    # All train frames when asked for more than there are.
    every = image_statistics(root, KEY, train, lengths, 10_000, SEED)
    assert len(every.sample) == len(train) * HORIZON
    assert freeze_processor(ws, release.release_id, CONFIG).processor_id == proc.processor_id
    other_proc = freeze_processor(ws, release.release_id, CONFIG.model_copy(update={"image_stats_seed": 9}))
    assert other_proc.processor_id != proc.processor_id


def test_golden_batch_holds_the_decoded_normalised_frames(frozen, independent):
    _, release, proc = frozen
    train = release.split_episodes("train")
    assert [(g.episode_index, g.frame_index) for g in proc.golden.frames] == [
        (train[0], 0), (train[1], 0), (train[0], HORIZON - 1)]
    st = proc.image_stats[KEY]
    for g in proc.golden.frames:
        assert KEY in g.digests and STATE_KEY in g.digests
        img = independent[(g.episode_index, g.frame_index)].astype(np.float64) / 255.0  # (H, W, 3)
        expected = ((img - np.asarray(st.mean)) / np.asarray(st.std)).mean(axis=(0, 1))  # (3,)
        np.testing.assert_allclose(g.values[KEY], expected, rtol=0, atol=1e-5)
    out = normalize_image(proc, KEY, independent[(train[0], 0)])
    assert out.shape == (3, SIZE, SIZE) and out.dtype == np.float32
    with pytest.raises(ConfigError, match=r"must be uint8 frames of shape \(32, 32, 3\)"):
        normalize_image(proc, KEY, independent[(train[0], 0)][:16])


def test_lerobot_hand_off_carries_the_image_stats(frozen):
    _, _, proc = frozen
    stats = lerobot_stats(proc)
    assert stats[KEY]["mean"].shape == (3, 1, 1)
    np.testing.assert_allclose(stats[KEY]["std"].reshape(3), proc.image_stats[KEY].std, rtol=1e-6)
    assert lerobot_normalization_mapping(proc)["VISUAL"] == "MEAN_STD"


def _forge(ws, proc, **image_update):
    """A manifest whose camera statistics are edited, its id recomputed (so the id check passes)."""
    st = proc.image_stats[KEY].model_copy(update=image_update)
    forged = proc.model_copy(update={"image_stats": {KEY: st}})
    forged = forged.model_copy(update={"processor_id": processor_id_for(forged)})
    ws.manifest_path("processors", forged.processor_id).write_text(forged.model_dump_json())
    return forged


def test_verify_passes_then_catches_an_edited_image_mean(frozen):
    ws, release, proc = frozen
    assert verify_processor(ws, proc.processor_id) == []
    mean = list(proc.image_stats[KEY].mean)
    mean[0] += 0.01
    forged = _forge(ws, proc, mean=mean)
    problems = verify_processor(ws, forged.processor_id)
    assert (f"image statistics of {KEY!r} differ when re-derived from its sampled frames "
            "(max |delta mean| 0.01)") in problems, problems
    # The golden batch normalised with the edited mean differs too, and says where.
    assert any(p.startswith("golden batch: episode 0 frame 0: observation.images.agentview differs")
               for p in problems), problems
    # The re-derivation itself, without the manifest around it.
    root = ws.release_dir(release.release_id)
    st = proc.image_stats[KEY]
    again = _image_stats_of(root, KEY, [tuple(x) for x in st.sample], st.seed)
    assert _same_image_stats(again, st) and not _same_image_stats(again, forged.image_stats[KEY])


def test_verify_refuses_a_sample_reaching_into_test(frozen):
    ws, _, proc = frozen
    sample = [*proc.image_stats[KEY].sample[:-1], (TEST[0], 0)]
    forged = _forge(ws, proc, sample=sorted(sample))
    problems = verify_processor(ws, forged.processor_id)
    assert (f"image statistics of {KEY!r} sample episode(s) {TEST}, which are not train episodes"
            in problems), problems


def test_camera_keys_cannot_be_renormalised(frozen):
    ws, release, _ = frozen
    for mode in ("min_max", "identity"):
        config = CONFIG.model_copy(update={"normalization": {KEY: mode}})
        with pytest.raises(ConfigError) as e:
            freeze_processor(ws, release.release_id, config)
        assert str(e.value).startswith(f"processor config normalizes camera {KEY!r}; cameras are normalised "
                                       "per channel"), str(e.value)


def test_a_camera_that_is_not_rgb_is_a_config_error(camera_dataset, tmp_path):
    root = copy_dataset(camera_dataset, tmp_path / "gray")

    def gray(info: dict) -> None:
        info["features"][KEY]["shape"] = [SIZE, SIZE, 1]
        info["features"][KEY]["info"]["video.channels"] = 1

    path = root / "meta/info.json"
    info = json.loads(path.read_text())
    gray(info)
    path.write_text(json.dumps(info, indent=4))
    ws = init_workspace(tmp_path / "ws")
    # The freeze already decodes the last frame each file must hold: an RGB video under a
    # one-channel feature is refused there, naming the file, the episode and both shapes.
    with pytest.raises(DatasetError, match=r"file-000\.mp4: episode 2 frame 15 .*the video frame is "
                                           rf"\({SIZE}, {SIZE}, 3\), the feature says \({SIZE}, {SIZE}, 1\)"):
        freeze_dataset(ws, root, FreezeOptions(split=SPLIT))
    assert not list((ws.root / "manifests" / "releases").glob("*.json"))  # nothing frozen
