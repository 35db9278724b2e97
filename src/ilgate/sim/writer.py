"""Writing a LeRobotDataset v3 with ilgate's sidecar, whole or not at all.

``collect`` and ``dagger`` both write through :class:`DatasetWriter`: the dataset is built in a
staging folder beside ``out`` and renamed into place by ``commit``, so ``out`` is either absent
or complete (an interrupted run leaves nothing). The writer also makes the metadata
canonical: lerobot emits ``meta/stats.json`` with its keys in an order that depends on
``PYTHONHASHSEED``, and a release hashes every file, so the same episodes collected twice must
give the same bytes.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

from ilgate.errors import DatasetError, IlgateError, UsageError
from ilgate.fsio import atomic_write_json, loads_json, make_dirs
from ilgate.release.manifest import SIDECAR, TaskCard
from ilgate.sim.tasks import (
    ACTION_KEY,
    ENV_STATE_KEY,
    LABEL_SOURCE_KEY,
    NOISE_KEY,
    PHASE_KEY,
    PROJECTION_KEY,
    SENT_KEY,
    STATE_KEY,
)

STATS = "meta/stats.json"


def features(card: TaskCard) -> dict[str, dict]:
    """lerobot feature spec; `names` carry the documented component order. A card without an
    environment-state key (``env_state_key`` None: ALOHA records no privileged state) writes no
    such column."""
    layout = card.observation_layout
    vec = lambda names: {"dtype": "float32", "shape": (len(names),), "names": list(names)}  # noqa: E731
    # Cameras as lerobot video features: frames are encoded to one MP4 per camera and file by
    # lerobot's own writer (its default codec, recorded in the task card after the write).
    hwc = ["height", "width", "channels"]
    cams = {c.key: {"dtype": "video", "shape": (c.height, c.width, 3), "names": hwc} for c in card.cameras}
    env_state = {ENV_STATE_KEY: vec(layout[ENV_STATE_KEY])} if card.env_state_key is not None else {}
    return {
        **cams,
        STATE_KEY: vec(layout[STATE_KEY]),
        **env_state,
        ACTION_KEY: vec(card.action_names),  # the expert's clean label
        SENT_KEY: vec(card.action_names),  # what reached the controller (perturbed, projected)
        PROJECTION_KEY: vec(["projection_active"]),
        NOISE_KEY: vec(["noise_sigma"]),  # DART: σ of the perturbation on this frame's executed action
        PHASE_KEY: {"dtype": "int64", "shape": (1,), "names": ["phase"]},
        LABEL_SOURCE_KEY: {"dtype": "int64", "shape": (1,), "names": ["label_source"]},
    }


def check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out} already exists and is not an empty folder; choose a new path")


@contextlib.contextmanager
def _skip_image_embedding(feature_spec: dict):
    """lerobot's writer maps `embed_table_storage` over every row (`batched=False`) before the
    parquet write: ~4 ms a frame here, as long as the simulation itself. Without image
    features it is the identity, so skip it; everything else of the writer runs unchanged."""
    from lerobot.datasets import dataset_writer

    # Video features are encoded from the images lerobot keeps on disk, not embedded in the parquet.
    if any(ft["dtype"] == "image" for ft in feature_spec.values()):
        yield
        return
    original = dataset_writer.embed_images
    dataset_writer.embed_images = lambda dataset: dataset
    try:
        yield
    finally:
        dataset_writer.embed_images = original


def quiet_encoder() -> None:
    """The video encoder's own chatter off the user's terminal: SVT-AV1 prints its banner and
    settings on stderr for every episode (``SVT_LOG`` 1 keeps its errors), and libav logs the mp4
    muxer's passes; errors still raise through PyAV."""
    os.environ.setdefault("SVT_LOG", "1")
    import av

    av.logging.set_level(av.logging.ERROR)


@contextlib.contextmanager
def encoder_output_captured(enabled: bool = True):
    """FFmpeg's muxer logs through its default callback, which lerobot restores after every encode
    (``av.logging.restore_default_callback``): its lines go to file descriptor 2 whatever Python's
    logging says. While lerobot encodes, fd 2 points at a scratch file; the lines are dropped
    unless the encode fails, when the last of them join the error."""
    if not enabled:
        yield
        return
    import sys
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as scratch:
        os.dup2(scratch.fileno(), 2)
        try:
            yield
        except Exception as exc:
            os.dup2(saved, 2)
            scratch.seek(0)
            tail = " ".join(scratch.read().decode(errors="replace").split())[-300:]
            raise DatasetError(f"the video encoder failed: {' '.join(str(exc).split())[:200]}"
                               + (f" (encoder said: {tail})" if tail else "")) from exc
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def canonical_metadata(root: Path) -> None:
    """Rewrite lerobot's ``meta/stats.json`` with sorted keys (its order varies between runs)."""
    path = Path(root) / STATS
    if path.is_file():
        try:
            stats = loads_json(path.read_bytes(), finite=False)
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{path}: lerobot wrote stats that are not JSON: {exc}") from exc
        atomic_write_json(path, stats)


def with_encoding(card: TaskCard, root: Path) -> TaskCard:
    """``card`` with each camera's storage (codec, pixel format, container) read back from the
    ``meta/info.json`` lerobot wrote, so the card says how the frames were encoded."""
    if not card.cameras:
        return card
    info = loads_json((Path(root) / "meta/info.json").read_bytes())
    cams = []
    for cam in card.cameras:
        meta = (info.get("features", {}).get(cam.key, {}) or {}).get("info", {}) or {}
        enc = {k.removeprefix("video."): str(v) for k, v in meta.items()
               if k in ("video.codec", "video.pix_fmt", "video.fps", "video.is_depth_map")}
        cams.append(cam.model_copy(update={"encoding": {**cam.encoding, **enc, "container": "mp4"}}))
    return card.model_copy(update={"cameras": cams})


class DatasetWriter:
    """``with DatasetWriter(out, card, repo_id, instruction) as w: w.add(frame) …; w.end_episode();
    w.commit(sidecar_episodes)``. Leaving the block without ``commit`` (an error, Ctrl-C)
    removes the staging folder and leaves ``out`` untouched."""

    def __init__(self, out: Path, card: TaskCard, repo_id: str, instruction: str, robot_type: str = "panda"):
        self.out = Path(out).absolute()
        check_out(self.out)
        self.card, self.repo_id, self.instruction, self.robot_type = card, repo_id, instruction, robot_type
        self.staging = self.out.parent / f".{self.out.name}.staging-{os.getpid()}"
        self.spec = features(card)
        self._ds = None
        self._stack = contextlib.ExitStack()
        self.committed = False

    def __enter__(self) -> DatasetWriter:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset  # heavy import, only when writing

        if self.card.cameras:
            quiet_encoder()

        try:
            if self.staging.exists():
                shutil.rmtree(self.staging)
            make_dirs(self.out.parent)
            self._ds = LeRobotDataset.create(repo_id=self.repo_id, root=self.staging, fps=self.card.fps,
                                             features=self.spec, robot_type=self.robot_type,
                                             use_videos=bool(self.card.cameras))
            self._stack.enter_context(_skip_image_embedding(self.spec))
        except OSError as exc:  # no folder can be made there: a name too long, /proc, no permission
            shutil.rmtree(self.staging, ignore_errors=True)
            raise IlgateError(f"--out {self.out}: cannot write a dataset there "
                              f"({exc.strerror or exc})") from exc
        except BaseException:
            shutil.rmtree(self.staging, ignore_errors=True)
            raise
        return self

    def add(self, frame: dict[str, Any]) -> None:
        missing = [c.key for c in self.card.cameras if c.key not in frame]
        if missing:
            raise DatasetError(f"a frame for {self.out} lacks the camera image(s) {', '.join(missing)}")
        self._ds.add_frame({**frame, "task": self.instruction})

    def end_episode(self) -> None:
        with encoder_output_captured(bool(self.card.cameras)):
            self._ds.save_episode()

    def commit(self, episodes: dict[str, dict[str, Any]]) -> Path:
        """Finalize, write the sidecar (task card + per-episode groups and attributes), rename."""
        with encoder_output_captured(bool(self.card.cameras)):
            self._ds.finalize()
        self._stack.close()
        canonical_metadata(self.staging)
        self.card = card = with_encoding(self.card, self.staging)  # what the sidecar says, encoding included
        atomic_write_json(self.staging / SIDECAR, {"task_card": card.model_dump(mode="json"),
                                                   "episodes": episodes})
        if self.out.exists():
            self.out.rmdir()  # empty (checked above); rename cannot replace it on every platform
        os.replace(self.staging, self.out)
        self.committed = True
        return self.out

    def __exit__(self, exc_type, exc, tb) -> None:
        self._stack.close()
        if not self.committed:
            shutil.rmtree(self.staging, ignore_errors=True)


__all__ = ["DatasetWriter", "canonical_metadata", "check_out", "features", "with_encoding"]
