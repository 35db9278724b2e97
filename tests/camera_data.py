"""One tiny camera collection shared by the camera, video and image-processor tests.

Collection is the slow part (robosuite physics plus an offscreen frame a tick, ~0.2 s a frame on
these machines), so it is made once per session (``camera_dataset`` in ``tests/conftest.py``) and
never modified: a test that corrupts data copies it first (:func:`copy_dataset`).

Three Lift episodes cut to ``HORIZON`` ticks (so unsuccessful: the video path, not the expert,
is under test), in the default scene only (one environment, one GL context), one 32x32 camera.
Operators cycle direct, lateral, cautious, so splitting by operator with ``lateral`` held out
for test leaves episodes 0 and 2 in train and 1 in test, the middle one of the video file.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from ilgate.release.splits import SplitRequest
from ilgate.sim.tasks.lift import LIFT

CAMERA = "agentview"
KEY = f"observation.images.{CAMERA}"
SIZE = 32
EPISODES = 3
HORIZON = 16
SEED = 5
TASK = dataclasses.replace(LIFT, horizon=HORIZON)
VIDEO = f"videos/{KEY}/chunk-000/file-000.mp4"
DATA = "data/chunk-000/file-000.parquet"
EPISODES_META = "meta/episodes/chunk-000/file-000.parquet"
SPLIT = SplitRequest(split_by=("operator",), test={"operator": ("lateral",)})
TRAIN, TEST = [0, 2], [1]


@dataclass(frozen=True)
class CameraDataset:
    root: Path  # the collected LeRobotDataset (do not modify)
    summary: dict  # what collect() returned
    sidecar: dict  # meta/ilgate.json


def collect_camera_dataset(out: Path) -> CameraDataset:
    from ilgate.sim.collect import collect

    summary = collect(TASK, EPISODES, SEED, out, progress=False, scenes=["default"],
                      cameras=f"{CAMERA}:{SIZE}x{SIZE}")
    sidecar = json.loads((out / "meta/ilgate.json").read_text())
    return CameraDataset(root=out, summary=summary, sidecar=sidecar)


def copy_dataset(src: CameraDataset, dest: Path) -> Path:
    """A private, writable copy of the shared dataset."""
    return Path(shutil.copytree(src.root, dest))
