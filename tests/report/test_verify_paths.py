"""gate check reads only inside a release for the files a release manifest lists."""

from __future__ import annotations

import json

import pytest

from ilgate.hashing import file_sha256
from ilgate.report.verify import CheckResult, _check_release, _Files


@pytest.mark.parametrize("bad", ["../secret.txt", "/etc/hostname", "data/../../secret.txt"])
def test_a_release_file_outside_the_release_is_a_problem_and_never_read(tmp_path, bad):
    (tmp_path / "secret.txt").write_text("not the release's")
    (tmp_path / "rel").mkdir()
    (tmp_path / "rel" / "ok.parquet").write_bytes(b"x")
    manifest = tmp_path / "manifest.json"
    manifest.write_text(json.dumps({"files": [
        {"path": "ok.parquet", "size": 1, "sha256": file_sha256(tmp_path / "rel" / "ok.parquet")},
        {"path": bad, "size": 0, "sha256": "0" * 64}]}))
    result = CheckResult(decision_path=tmp_path / "decision.json")
    _check_release(
        _Files(tmp_path, result),
        {"manifest": {"path": "manifest.json", "sha256": file_sha256(manifest)}, "files_root": "rel"},
        tmp_path,
    )
    assert result.problems == [f"release manifest names a file outside the release: {bad!r}"]
    assert result.files_checked == 3  # the manifest, the good file and the refused one
