"""The store's commit: durable in order, and race-free when two freezes of the same data meet."""

from __future__ import annotations

import errno
import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

from ilgate.fsio import fsync_dir as real_fsync_dir
from ilgate.fsio import staging_prefix
from ilgate.release import store
from ilgate.release.freeze import freeze_dataset, verify_release


def test_two_freezes_racing_to_the_final_rename_give_one_intact_release(ws, dataset, monkeypatch):
    # Both freezes stage everything, see no release folder yet, and meet at the barrier just
    # before renaming their trees into place: one rename(2) lands on the other's non-empty tree.
    barrier = threading.Barrier(2, timeout=60)
    real_replace = os.replace
    lost = []

    def replace(src, dst, **kw):
        if Path(dst).parent == ws.store / "releases" and Path(src).name == "tree":
            barrier.wait()
        try:
            return real_replace(src, dst, **kw)
        except OSError as exc:
            if exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
                lost.append(exc)
            raise

    monkeypatch.setattr(os, "replace", replace)
    results, errors = [], []

    def freeze():
        try:
            results.append(freeze_dataset(ws, dataset).release_id)
        except BaseException as exc:  # noqa: BLE001 - the test reports whatever a thread raised
            errors.append(exc)

    threads = [threading.Thread(target=freeze) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert len(results) == 2 and results[0] == results[1]
    assert lost, "the two renames did not collide; the race was not exercised"
    assert verify_release(ws, results[0]) == []
    assert sorted(p.name for p in (ws.store / "releases").iterdir()) == [results[0]]
    assert not (ws.store / "tmp").exists() or not any((ws.store / "tmp").iterdir())


def test_commit_syncs_blob_folders_and_the_tree_before_the_release_folder(ws, dataset, monkeypatch):
    synced = []
    monkeypatch.setattr(store, "fsync_dir", lambda folder: (synced.append(folder), real_fsync_dir(folder)))
    rid = freeze_dataset(ws, dataset).release_id
    releases = ws.store / "releases"
    assert releases in synced
    last = synced.index(releases)
    assert any(p.parent == ws.objects() for p in synced[:last])  # objects/<xx>/ before the tree
    assert any("tree" in p.parts for p in synced[:last])  # the staged tree's links before its rename
    assert stat.S_IMODE(next((releases / rid).rglob("*.parquet")).stat().st_mode) == store.BLOB_MODE


def test_a_killed_freezes_staging_is_swept_by_the_next_one(ws, dataset):
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    dead = ws.scratch() / f"{staging_prefix(store.STAGING)}{int(gone.stdout)}-0000"
    (dead / "objects").mkdir(parents=True)
    (dead / "objects" / "0.part").write_bytes(b"half a blob")
    live = ws.scratch() / f"{staging_prefix(store.STAGING)}{os.getpid()}-1111"  # a freeze still running here
    live.mkdir()
    other_host = ws.scratch() / "freeze-elsewhere-1-2222"  # another machine sharing the store
    other_host.mkdir()
    freeze_dataset(ws, dataset)
    assert not dead.exists() and live.is_dir() and other_host.is_dir()
