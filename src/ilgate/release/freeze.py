"""Freeze a LeRobotDataset into an immutable release; load and verify releases.

Order of work (why): metadata, task card, groups and splits are checked first (cheap, no store
access); then one pass over the files stages their bytes under ``ws.scratch()`` while hashing
them, and the data files are validated and reduced to train-only statistics from the same
bytes; only when all of that succeeded do blobs, the release tree and — last, atomically — the
manifest move into place.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ilgate.errors import DatasetError, IntegrityError, UsageError
from ilgate.fsio import atomic_write_bytes
from ilgate.hashing import canonical, digest, pretty_json
from ilgate.release import video
from ilgate.release.blobs import BlobWriters
from ilgate.release.manifest import Episode, ReleaseManifest, TaskCard, release_id_for
from ilgate.release.robot import card_from, check_limits, read_card_file
from ilgate.release.scan import scan_data
from ilgate.release.source import DatasetSource, episode_info, open_source, task_card_for
from ilgate.release.splits import SplitRequest, make_splits, split_groups, split_of
from ilgate.release.store import Staging, tree_problems
from ilgate.workspace import Workspace

KIND = "datasets"


@dataclass(frozen=True)
class FreezeOptions:
    split: SplitRequest = field(default_factory=SplitRequest)
    groups_file: Path | None = None  # episode -> group keys, for data without ilgate's sidecar
    parent: str | None = None  # a release id (or prefix) this one derives from
    inherit_split: bool = False  # with parent: keep its split for its episodes, added episodes in train
    action_key: str | None = None  # override / choose the training target column
    state_key: str | None = None
    env_state_key: str | None = None
    jobs: int | None = None  # hashing threads (1: the scan's own thread); None: the CPUs this process may use
    follow_symlinks: bool = False  # read files that resolve outside the dataset folder (hub caches)
    robot_card: Path | None = None  # a robot card file (ilgate.release.robot), checked against the data


def freeze_dataset(
    ws: Workspace, source_dir: Path, options: FreezeOptions = FreezeOptions()
) -> ReleaseManifest:
    src = open_source(Path(source_dir), options.follow_symlinks)
    parent_manifest = load_release(ws, options.parent)[0] if options.parent else None
    parent = parent_manifest.release_id if parent_manifest else None
    card = task_card_for(src, action_key=options.action_key, state_key=options.state_key,
                         env_state_key=options.env_state_key)
    if options.robot_card is not None:
        card = with_robot_card(src, card, options.robot_card)
    infos = episode_info(src, options.groups_file)
    request = options.split
    if options.inherit_split:
        if parent_manifest is None:
            raise UsageError("inheriting a split needs a parent release")
        request = replace(request, inherit=parent_manifest.splits, inherit_from=parent)
    # A camera's videos must hold its rows before anything is staged (container metadata only).
    video.check_videos(src.root, dict(src.lengths))
    splits = make_splits(split_groups(infos), request)
    where = split_of(splits)
    schema = {k: f.model_dump(mode="json") for k, f in src.features.items()}

    # Every file is read once: the data files by the scan, which checks them and reduces them to
    # statistics while BlobWriters hashes and stages their bytes on worker threads; the other
    # files are copied whole on the same workers meanwhile.
    with Staging(ws) as staging:
        with BlobWriters(staging, options.jobs or available_cpus()) as writers:
            data_files = set(src.data_files)
            for rel in src.files:
                if rel not in data_files:
                    writers.copy(rel, src.root / rel)
            stats = scan_data(src, where, writers)
        episodes = [
            Episode(
                episode_index=ep,
                length=src.lengths[ep],
                groups=dict(sorted(info.groups.items())),
                seed=info.seed,
                init_bin=info.init_bin,
                success=info.success,
                noise_sigma=info.noise_sigma,
                dagger_round=info.dagger_round,
                split=where.get(ep, "excluded"),
            )
            for ep, info in sorted(infos.items())
        ]
        content = canonical({
            "format": "ilgate.release/1", "parent": parent, "source": src.version,
            "task_card": card.model_dump(mode="json"), "schema": schema, "schema_digest": digest(schema),
            "files": [staging.entries[rel].model_dump(mode="json") for rel in src.files],
            "episodes": [e.model_dump(mode="json") for e in episodes],
            "splits": splits.model_dump(mode="json"), "stats": stats.model_dump(mode="json"),
        })
        release_id = release_id_for(content)
        record = {"release_id": release_id, **content}
        manifest = ReleaseManifest.model_validate(record)
        # The manifest's text (pure Python, ~0.1 s for 8,000 episodes) is rendered while the
        # commit waits on the disk for its syncs.
        with ThreadPoolExecutor(1, thread_name_prefix="ilgate-manifest") as pool:
            text = pool.submit(pretty_json, record)
            staging.commit(release_id)
            atomic_write_bytes(ws.manifest_path(KIND, release_id), text.result())
    return manifest


def with_robot_card(src: DatasetSource, card: TaskCard, path: Path) -> TaskCard:
    """``card`` with the robot card at ``path``, checked against the dataset (DatasetError)."""
    given = src.features[card.action_key].names  # info.json's, when they are one string per dimension
    names = given if isinstance(given, list) and len(given) == src.dim(card.action_key) \
        and all(isinstance(n, str) for n in given) else None
    robot = card_from(read_card_file(path), source=f"robot card {path}", action_key=card.action_key,
                      dim=src.dim(card.action_key), data_names=names, fps=src.fps)
    if robot.limits:
        lo, hi = action_range(src, card.action_key)
        check_limits(robot, lo, hi, source=f"robot card {path}", what="the recorded actions")
    units = ", ".join(f"{n} {u}" for n, u in zip(robot.names, robot.units, strict=True))
    return card.model_copy(update={"robot_card": robot, "action_names": list(robot.names),
                                   "action_units": card.action_units or f"{robot.action_kind}: {units}"})


def action_range(src: DatasetSource, key: str) -> tuple[list[float], list[float]]:
    """Per-dimension min and max of column ``key`` over every frame of the dataset (all splits)."""
    lows, highs = [], []
    for rel in src.data_files:
        column = pq.read_table(src.root / rel, columns=[key]).column(key)
        if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
            column = pc.list_flatten(column)
        values = np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float64)
        if values.size:
            values = values.reshape(-1, src.dim(key))  # (frames, D)
            lows.append(values.min(axis=0))
            highs.append(values.max(axis=0))
    if not lows:
        raise DatasetError(f"{src.root}: no frames of {key!r} to check the robot card's limits against")
    return np.min(lows, axis=0).tolist(), np.max(highs, axis=0).tolist()


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask, e.g. under taskset or a container limit)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def load_release(ws: Workspace, release_id: str, *, verify: bool = False) -> tuple[ReleaseManifest, Path]:
    """The manifest and the release's LeRobotDataset root (``release_id`` may be a prefix).

    Verifies nothing unless ``verify`` (then any problem of ``verify_release`` raises).
    """
    _, manifest = ws.read_manifest(KIND, release_id, ReleaseManifest, "release_id")
    if verify and (problems := verify_release(ws, manifest.release_id)):
        raise IntegrityError(f"release {manifest.release_id} is damaged: " + "; ".join(problems[:5]))
    return manifest, ws.release_dir(manifest.release_id)


def verify_release(ws: Workspace, release_id: str) -> list[str]:
    """Every problem with a release: its manifest against its id, and every file re-hashed."""
    manifest, root = load_release(ws, release_id)
    problems = []
    if manifest.computed_id() != manifest.release_id:
        problems.append(f"manifest: content does not match its id (it hashes to {manifest.computed_id()})")
    st = manifest.stats
    if st.compute_digest({k: v.model_dump() for k, v in st.features.items()}, st.std_floor,
                         st.quantile_stride) != st.digest:
        problems.append("manifest: statistics do not match their digest")
    if digest(manifest.model_dump(mode="json", by_alias=True)["schema"]) != manifest.schema_digest:
        problems.append("manifest: schema does not match its digest")
    problems += tree_problems(root, manifest.files)
    return problems

