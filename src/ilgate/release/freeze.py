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

from ilgate.errors import IntegrityError, UsageError
from ilgate.fsio import atomic_write_bytes
from ilgate.hashing import canonical, digest, pretty_json
from ilgate.release.blobs import BlobWriters
from ilgate.release.manifest import Episode, ReleaseManifest, release_id_for
from ilgate.release.scan import scan_data
from ilgate.release.source import episode_info, open_source, task_card_for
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


def freeze_dataset(
    ws: Workspace, source_dir: Path, options: FreezeOptions = FreezeOptions()
) -> ReleaseManifest:
    src = open_source(Path(source_dir), options.follow_symlinks)
    parent_manifest = load_release(ws, options.parent)[0] if options.parent else None
    parent = parent_manifest.release_id if parent_manifest else None
    card = task_card_for(src, action_key=options.action_key, state_key=options.state_key,
                         env_state_key=options.env_state_key)
    infos = episode_info(src, options.groups_file)
    request = options.split
    if options.inherit_split:
        if parent_manifest is None:
            raise UsageError("inheriting a split needs a parent release")
        request = replace(request, inherit=parent_manifest.splits, inherit_from=parent)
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

