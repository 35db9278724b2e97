"""``ilgate export train-split``: a release's train episodes as a LeRobotDataset v3 of their own.

What a team hands to ``lerobot-train`` so that the checkpoint it ships never saw the test split:
lerobot trains on every episode of the dataset it is given and normalises with that dataset's
``meta/stats.json``, so the only honest input is one that holds the train episodes alone. Written
through lerobot's own writer (``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` /
``finalize``), so its statistics are computed from the train frames only (the release's exact
train-split statistics replace lerobot's float32 ones for its numeric features); the release's
columns are copied as recorded (the dtypes info.json gives), the episodes renumbered 0..n-1 in
release order. ``meta/ilgate_lineage.json`` records where it came from: the release id, the split,
and which release episode each exported episode is, so an adopted checkpoint trained on it can be
traced back to the release's train split.

Video and image features are not exported yet (one error naming them): the release reader is the
parquet frames reader. The output folder must not exist or be empty; it is written in a sibling
staging folder and renamed into place, so a failure leaves nothing behind.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from ilgate.errors import DatasetError, UsageError
from ilgate.fsio import atomic_write_text
from ilgate.release.frames import read_frames
from ilgate.release.freeze import load_release
from ilgate.workspace import Workspace

LINEAGE_FILE = "meta/ilgate_lineage.json"
LINEAGE_FORMAT = "ilgate.lineage/1"
# lerobot writes these itself for every frame; the rest of the schema is the release's own columns.
LEROBOT_DEFAULTS = ("index", "episode_index", "frame_index", "timestamp", "task_index")
TASKS_FILE = "meta/tasks.parquet"
STATS_FILE = "meta/stats.json"


def export_train_split(ws: Workspace, release_id: str, out: Path) -> dict[str, Any]:
    """Write the release's train episodes to ``out`` as a LeRobotDataset v3; its lineage record."""
    release, root = load_release(ws, release_id)
    out = Path(out).absolute()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out} exists and is not an empty folder")
    visual = [k for k, f in release.schema_.items() if f.dtype in ("video", "image")]
    if visual:
        raise DatasetError(f"release {release.release_id} has image/video features ({', '.join(visual)}), "
                           "which export train-split does not write yet")
    train = release.split_episodes("train")
    if not train:
        raise DatasetError(f"release {release.release_id} has no train episodes to export")
    columns = [k for k in release.schema_ if k not in LEROBOT_DEFAULTS]
    features = {k: {"dtype": release.schema_[k].dtype, "shape": tuple(release.schema_[k].shape),
                    "names": release.schema_[k].names} for k in columns}
    data = read_frames(root, [*columns, "task_index"], train)
    tasks = _tasks(root)
    staging = out.parent / f".{out.name}.staging"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        _write(staging, release.release_id, release.task_card.fps, features, data, tasks)
        _exact_stats(staging, release)
        lineage = {
            "format": LINEAGE_FORMAT, "release_id": release.release_id, "split": "train",
            "episodes": {str(i): int(e) for i, e in enumerate(data.episode_index.tolist())},
            "frames": int(len(data)),
            "statistics": "meta/stats.json: from these train episodes only; the release's own train-split "
                          "statistics for its numeric features (float64, std floored), lerobot's for the "
                          "rest",
        }
        atomic_write_text(staging / LINEAGE_FILE, json.dumps(lineage, indent=2, sort_keys=True) + "\n")
        if out.exists():
            out.rmdir()
        staging.rename(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return {**lineage, "out": str(out)}


# What lerobot's float32 pass gets wrong and ilgate's statistics get right: a feature whose mean is
# large against its std (a cube's height, ~0.82 m +- 0.003) loses ~7 % of its std to cancellation.
EXACT_STATS = ("mean", "std", "min", "max", "q01", "q99")


def _exact_stats(root: Path, release: Any) -> None:
    """Replace lerobot's statistics of the release's numeric features with the release's train-split
    ones (the same frames), so a checkpoint lerobot-train normalises with them is seen to use exactly
    the processor's statistics rather than a float32 approximation of them."""
    path = root / STATS_FILE
    doc = json.loads(path.read_text())
    for key, st in release.stats.features.items():
        if key in doc:
            doc[key].update({name: list(getattr(st, name)) for name in EXACT_STATS})
    atomic_write_text(path, json.dumps(doc, indent=4, sort_keys=True) + "\n")


def _tasks(root: Path) -> dict[int, str]:
    """task_index -> task string of the release's ``meta/tasks.parquet`` (lerobot v3: the task string
    is the table's index)."""
    try:
        table = pq.read_table(root / TASKS_FILE).to_pandas()
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{root / TASKS_FILE}: cannot read the tasks: {exc}") from exc
    if "task_index" not in table.columns:
        raise DatasetError(f"{root / TASKS_FILE}: no task_index column")
    names = table["task"] if "task" in table.columns else table.index
    return {int(i): str(t) for i, t in zip(table["task_index"], names, strict=True)}


def _write(root: Path, release_id: str, fps: int, features: dict[str, dict[str, Any]], data: Any,
           tasks: dict[int, str]) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # heavy import, only when writing

    ds = LeRobotDataset.create(repo_id=f"ilgate/{release_id}-train", root=root, fps=fps, features=features,
                               use_videos=False)
    dtypes = {k: np.dtype(f["dtype"]) for k, f in features.items()}
    for e in range(len(data.lengths)):
        lo, n = int(data.starts[e]), int(data.lengths[e])
        for t in range(lo, lo + n):
            frame = {k: data.columns[k][t].astype(dtypes[k]).reshape(features[k]["shape"]) for k in features}
            task = tasks.get(int(data.columns["task_index"][t, 0]))
            if task is None:
                raise DatasetError(f"release {release_id}: frame {t - lo} of an episode names task_index "
                                   f"{int(data.columns['task_index'][t, 0])}, which meta/tasks.parquet lacks")
            ds.add_frame({**frame, "task": task})
        ds.save_episode()
    ds.finalize()
