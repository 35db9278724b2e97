"""A checkpoint id hashes what determines the weights, not the git state of the tree around it.

The tree is a real git repository (a copy of ilgate's sources beside a README), so the edit is a
real one: the README changed but uncommitted (dirty), then committed (a new commit). Training
the same inputs in each state gives one checkpoint id; the commit and dirty flag are recorded
as provenance outside the hash.
"""

from __future__ import annotations

import shutil
import subprocess

import pytest

from ilgate import provenance
from ilgate.policies.checkpoint import FORMAT, UNHASHED, CheckpointManifest, read_manifest
from ilgate.train.loop import train


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", *args],
                   check=True, capture_output=True)


@pytest.fixture
def source_repo(tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    shutil.copytree(
        provenance._PACKAGE, repo / "src" / "ilgate", ignore=shutil.ignore_patterns("__pycache__")
    )
    (repo / "README.md").write_text("# ilgate\n")
    _git(repo, "init", "-q")
    _git(repo, "add", "README.md", "src")
    _git(repo, "commit", "-q", "-m", "first")
    monkeypatch.setattr(provenance, "_PACKAGE", repo / "src" / "ilgate")
    provenance.code_commit.cache_clear()
    provenance.code_digest.cache_clear()
    yield repo
    provenance.code_commit.cache_clear()  # the next caller computes the real checkout's again
    provenance.code_digest.cache_clear()


def test_a_readme_edit_leaves_the_checkpoint_id(tiny_release, source_repo):
    r = tiny_release
    ids, seen = [], []
    for edit in ("none", "uncommitted", "committed"):
        if edit == "uncommitted":
            (source_repo / "README.md").write_text("# ilgate\n\nA sentence about nothing that runs.\n")
        if edit == "committed":
            _git(source_repo, "commit", "-q", "-am", "README")
        provenance.code_commit.cache_clear()
        seen.append(provenance.code_commit())
        m = train(r.ws, "bc", r.release_id, r.processor_id, r.tiny_config("bc"), seed=0, progress=False,
                  resume=False)
        ids.append(m.checkpoint_id)
    assert seen[0][1] is False and seen[1] == (seen[0][0], True) and seen[2][0] != seen[0][0]
    assert len(set(ids)) == 1, ids
    m = read_manifest(r.ws, ids[0])
    assert m.format == FORMAT and m.dependencies_digest == provenance.lock_digest()
    assert {"code_commit", "code_dirty"} <= UNHASHED[m.format]


def test_format_1_manifests_still_hash_their_commit(tiny_release):
    """A checkpoint written before /2 keeps verifying: its digest is the one it was sealed with."""
    r = tiny_release
    m = train(r.ws, "bc", r.release_id, r.processor_id, r.tiny_config("bc"), seed=0, progress=False)
    old = CheckpointManifest.model_validate({**m.model_dump(mode="json"), "format": "ilgate.checkpoint/1"})
    moved = old.model_copy(update={"code_commit": "another"})
    assert moved.computed_digest() != old.computed_digest()
    assert m.model_copy(update={"code_commit": "another"}).computed_digest() == m.computed_digest()
