"""Cameras: the --cameras grammar, an unknown camera refused before anything is written, and a
real collection whose frames lerobot decodes exactly as ilgate's reader does and which match
what the renderer draws (tests/camera_data.py makes the collection, once a session)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tests.camera_data import CAMERA, EPISODES, HORIZON, KEY, SIZE, TASK
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.errors import UsageError
from ilgate.release.frames import read_frames
from ilgate.sim.cameras import DEFAULT_HEIGHT, MAX_PIXELS, CameraSpec, parse_cameras
from ilgate.sim.envs import make_env

pytestmark = pytest.mark.sim

# Mean absolute difference, in 0..255 levels, between a frame drawn now and its AV1 (crf 30,
# yuv420p) copy in the collection: measured 2.4-2.7 at 32x32; a flipped or other frame is 5-70.
CODEC_MEAN_LEVELS = 4.0


# ---- the --cameras grammar ------------------------------------------------------------------
def test_parse_cameras_defaults_and_explicit_sizes():
    assert DEFAULT_HEIGHT == 84
    assert parse_cameras("agentview:32x48, robot0_eye_in_hand") == [
        CameraSpec("agentview", 32, 48), CameraSpec("robot0_eye_in_hand", 84, 84)]
    assert parse_cameras(["frontview:2x2"]) == [CameraSpec("frontview", 2, 2)]
    assert parse_cameras(None) == []
    assert parse_cameras("agentview:32x48")[0].key == "observation.images.agentview"


@pytest.mark.parametrize("text, message", [
    ("agentview,agentview:32x32", "--cameras: camera 'agentview' is named twice"),
    ("agentview,,frontview", "--cameras: an empty camera name; write NAME[:HxW],… e.g. agentview:84x84"),
    ("agentview:0x32", "--cameras: camera 'agentview': resolution must be positive, got 0x32"),
    ("agentview:32x-4", "--cameras: camera 'agentview': resolution must be positive, got 32x-4"),
    ("birdview:33x32", "--cameras: camera 'birdview': 33x32 has an odd side; the video encoder (yuv420p) "
                       "needs even heights and widths"),
    ("birdview:32x31", "--cameras: camera 'birdview': 32x31 has an odd side"),
    ("sideview:1026x1024", f"--cameras: camera 'sideview': 1026x1024 is 1,050,624 pixels a frame, more than "
                           f"the {MAX_PIXELS:,} an episode's frames can hold in memory"),
    ("agentview:32", "--cameras: 'agentview:32' is not NAME[:HxW] (e.g. agentview:84x84)"),
    ("agent view", "--cameras: 'agent view' is not NAME[:HxW]"),
], ids=["duplicate", "empty", "zero", "negative", "odd-height", "odd-width", "too-large", "no-width",
        "space"])
def test_parse_cameras_refuses_bad_items_naming_them(text, message):
    with pytest.raises(UsageError) as e:
        parse_cameras(text)
    assert str(e.value).startswith(message), str(e.value)


def test_the_largest_allowed_frame_is_accepted():
    assert parse_cameras("agentview:1024x1024") == [CameraSpec("agentview", 1024, 1024)]


# ---- an unknown camera through the CLI ---------------------------------------------------------
def test_unknown_camera_is_one_error_line_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["collect", "--task", "lift", "--episodes", "1", "--out", str(out),
                                   "--cameras", "nosuchcam", "--workers", "1"])
    assert res.exit_code == 2, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "Error: --cameras: the environment has no camera 'nosuchcam'; it has "), res.stderr
    assert {"agentview", "robot0_eye_in_hand", "frontview"} <= set(lines[0].split("it has ")[1].split(", "))
    assert res.stdout == ""
    assert not out.exists() and list(tmp_path.iterdir()) == []


# ---- the collected dataset -----------------------------------------------------------------------
def test_info_and_task_card_describe_the_camera(camera_dataset):
    info = json.loads((camera_dataset.root / "meta/info.json").read_text())
    feature = info["features"][KEY]
    assert feature["dtype"] == "video" and feature["shape"] == [SIZE, SIZE, 3]
    assert feature["names"] == ["height", "width", "channels"]
    assert info["total_episodes"] == EPISODES and info["total_frames"] == EPISODES * HORIZON
    (cam,) = camera_dataset.sidecar["task_card"]["cameras"]
    assert (cam["name"], cam["key"], cam["height"], cam["width"]) == (CAMERA, KEY, SIZE, SIZE)
    assert cam["sees"].startswith("the table, the object and the arm")
    enc = cam["encoding"]
    assert enc["codec"] == feature["info"]["video.codec"] == "av1"
    assert enc["pix_fmt"] == feature["info"]["video.pix_fmt"] == "yuv420p"
    assert enc["container"] == "mp4" and enc["renderer"] == "mujoco" and enc["fps"] == "20"
    assert camera_dataset.summary["cameras"] == [cam]


def test_lerobot_decodes_the_same_frames_as_ilgates_reader(camera_dataset):
    """lerobot's own loader (PyAV fallback here) and ilgate's reader decode one stream; every row's
    frame must agree to float rounding (measured max |diff| 3e-8 after lerobot's /255)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("ilgate/lift", root=camera_dataset.root)
    ours = read_frames(camera_dataset.root, [KEY], range(EPISODES))
    frames = ours.columns[KEY]  # (N, H, W, 3) uint8
    assert frames.shape == (EPISODES * HORIZON, SIZE, SIZE, 3) and frames.dtype == np.uint8
    assert ours.images[KEY] is frames
    assert len(ds) == len(frames)
    worst = 0.0
    for i in range(len(ds)):
        item = ds[i]
        x = item[KEY].numpy()  # (3, H, W) float32 in [0, 1]
        assert x.shape == (3, SIZE, SIZE)
        assert (int(item["episode_index"]), int(item["frame_index"])) == (i // HORIZON, i % HORIZON)
        ref = np.moveaxis(frames[i], -1, 0).astype(np.float64) / 255.0
        worst = max(worst, float(np.abs(x - ref).max()))
    assert worst <= 1e-6, worst
    # The frames are not trivially equal: the scene changes along an episode and across seeds.
    assert np.abs(frames[0].astype(int) - frames[HORIZON - 1]).mean() > 5


def test_collected_first_frame_is_what_the_renderer_draws_at_reset(camera_dataset):
    ep = camera_dataset.sidecar["episodes"]["0"]
    env = make_env(TASK, ep["seed"], scene=ep["groups"]["scene"], cameras=[CameraSpec(CAMERA, SIZE, SIZE)])
    try:
        obs = env.reset(seed=ep["seed"])
    finally:
        env.close()
    fresh = obs[KEY]
    assert fresh.shape == (SIZE, SIZE, 3) and fresh.dtype == np.uint8
    decoded = read_frames(camera_dataset.root, [KEY], [0]).columns[KEY].astype(np.int64)  # (T, H, W, 3)
    per_frame = np.abs(decoded - fresh.astype(np.int64)).mean(axis=(1, 2, 3))  # (T,)
    assert per_frame[0] < CODEC_MEAN_LEVELS, per_frame
    assert int(per_frame.argmin()) == 0, per_frame  # frame 0 is the reset frame, not a later one
    assert per_frame[-1] > 2 * CODEC_MEAN_LEVELS, per_frame
    # Stored upright and in RGB order, as drawn: a flipped or BGR copy would be far off.
    assert np.abs(decoded[0] - fresh[::-1].astype(np.int64)).mean() > 5 * CODEC_MEAN_LEVELS
    assert np.abs(decoded[0] - fresh[..., ::-1].astype(np.int64)).mean() > CODEC_MEAN_LEVELS
