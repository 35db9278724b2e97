"""Inputs stay inside: ids are checked before they become paths, manifest paths stay inside their
root, and a dataset file that resolves outside the dataset folder is refused unless the user
passes --follow-symlinks (a Hugging Face cache links every file into a blob folder)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from release_helpers import snapshot

from ilgate.release.freeze import load_release, verify_release

ID_RULE = "letters, digits, '-' and '_' only"


def freeze(cli, *args) -> str:
    result = cli("freeze-dataset", *args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)["release_id"]


def assert_error(result, message: str, code: int = 1) -> None:
    assert (result.exit_code, result.stderr, result.stdout) == (code, f"Error: {message}\n", ""), (
        result.output
    )


# ---- ids ----------------------------------------------------------------------------------
@pytest.mark.parametrize("ident", ["rel-*", "/etc/passwd", "rel-[0-9]", "rel-..", "rel-a/b", ""])
def test_verify_refuses_what_cannot_be_an_id(cli, ws, ident):
    assert_error(
        cli("verify", ident), f"{ident!r} is not a dataset id or id prefix (like rel-1f2e…: {ID_RULE})"
    )


def test_show_never_reads_a_manifest_outside_the_workspace(cli, ws, dataset):
    rid = freeze(cli, dataset)
    outside = ws.root / "outside"  # manifests/datasets/../../outside = <workspace>/outside
    outside.mkdir()
    shutil.copy(ws.manifest_path("datasets", rid), outside / f"{rid}.json")
    ident = f"../../outside/{rid}"
    assert_error(
        cli("show", ident), f"{ident!r} is not a dataset id or id prefix (like rel-1f2e…: {ID_RULE})"
    )
    assert_error(
        cli("verify", "proc-*"), f"'proc-*' is not a processor id or id prefix (like proc-1f2e…: {ID_RULE})"
    )


# ---- paths inside a manifest ------------------------------------------------------------------
@pytest.mark.parametrize("path", ["../../x", "/etc/hostname", "data/../../x", "./meta/info.json", "a//b"])
def test_verify_refuses_a_manifest_path_outside_its_root(cli, ws, dataset, path):
    rid = freeze(cli, dataset)
    manifest_path = ws.manifest_path("datasets", rid)
    doc = json.loads(manifest_path.read_text())
    doc["files"][0]["path"] = path
    manifest_path.write_text(json.dumps(doc))
    result = cli("verify", rid)
    assert result.exit_code == 1 and result.stdout == "", result.output
    assert result.stderr.startswith(f"Error: {manifest_path}: not a readable dataset manifest: ")
    assert f"file path must be relative, normalised and inside its root, got {path!r}" in result.stderr
    assert result.stderr.count("\n") == 1


# ---- symbolic links in a dataset ------------------------------------------------------------
def test_a_file_linking_outside_the_dataset_is_refused_and_nothing_is_written(cli, ws, dataset, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("a key that must not reach the store")
    (dataset / "meta" / "notes.txt").symlink_to(secret)
    before = snapshot(ws)
    result = cli("freeze-dataset", dataset)
    assert_error(
        result,
        f"{dataset / 'meta' / 'notes.txt'}: resolves to {secret}, outside the dataset folder "
        f"{dataset}; pass --follow-symlinks to read it anyway",
    )
    assert snapshot(ws) == before


def test_a_folder_linking_outside_the_dataset_is_refused(cli, ws, dataset, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "id_rsa").write_text("secret")
    (dataset / "meta" / "extra").symlink_to(elsewhere, target_is_directory=True)
    assert_error(
        cli("freeze-dataset", dataset),
        f"{dataset / 'meta' / 'extra'}: resolves to {elsewhere}, outside the dataset folder {dataset}; "
        "pass --follow-symlinks to read it anyway",
    )


def test_a_dataset_reached_through_a_linked_parent_is_inside(cli, ws, dataset, tmp_path):
    """Only where a file resolves matters, relative to where the folder itself resolves."""
    link = tmp_path / "via-link"
    link.symlink_to(dataset, target_is_directory=True)
    assert freeze(cli, link) == freeze(cli, dataset)


def test_links_inside_the_folder_are_read_as_their_targets_bytes(cli, ws, dataset):
    (dataset / "meta" / "info-copy.json").symlink_to("info.json")
    (dataset / "meta" / "loop").symlink_to("..", target_is_directory=True)  # a cycle is walked once
    rid = freeze(cli, dataset)
    manifest, root = load_release(ws, rid)
    paths = {f.path for f in manifest.files}
    assert "meta/info-copy.json" in paths and not any(p.startswith("meta/loop") for p in paths)
    copy = root / "meta" / "info-copy.json"
    assert not copy.is_symlink() and copy.read_bytes() == (dataset / "meta" / "info.json").read_bytes()
    assert verify_release(ws, rid) == []


def _as_hub_cache(dataset: Path, cache: Path) -> Path:
    """The dataset laid out as huggingface_hub caches it: snapshot files link into ../../blobs."""
    blobs, snapshot_dir = cache / "blobs", cache / "snapshots" / "abc123"
    blobs.mkdir(parents=True)
    for path in sorted(p for p in dataset.rglob("*") if p.is_file()):
        rel = path.relative_to(dataset)
        dest = snapshot_dir / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        blob = blobs / f"blob{len(list(blobs.iterdir()))}"
        shutil.copyfile(path, blob)
        dest.symlink_to(os.path.relpath(blob, dest.parent))
    return snapshot_dir


def test_a_hub_cache_needs_follow_symlinks_and_gives_the_same_release(cli, ws, dataset, tmp_path):
    snapshot_dir = _as_hub_cache(dataset, tmp_path / "hub" / "datasets--local--lift")
    result = cli("freeze-dataset", snapshot_dir)
    assert result.exit_code == 1 and "pass --follow-symlinks to read it anyway" in result.stderr
    assert freeze(cli, snapshot_dir, "--follow-symlinks") == freeze(cli, dataset)
