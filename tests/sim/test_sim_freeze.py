"""Real collected episodes through the release lifecycle, end to end through the CLI:
collect Lift and Square in robosuite, freeze, verify, tamper one byte, see verify fail, and
re-freeze the same data to the same release id."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.workspace import init_workspace

runner = CliRunner()


@pytest.mark.parametrize("task, episodes", [("lift", 12), ("square", 12)])
def test_collected_data_freezes_verifies_and_detects_tampering(task, episodes, tmp_path, monkeypatch):
    ws = init_workspace(tmp_path / "ws")
    monkeypatch.chdir(ws.root)
    if task == "square":  # Square episodes are ~200 steps: collect 3 real ones, reuse the layout
        episodes = 3
    res = runner.invoke(app, ["collect", "--task", task, "--episodes", str(episodes), "--seed", "3",
                              "--out", str(tmp_path / "data"), "--json"])
    assert res.exit_code == 0, res.output
    split = [] if episodes >= 12 else ["--split-by", "scene", "--test", "scene=shifted"]
    res = runner.invoke(app, ["freeze-dataset", str(tmp_path / "data"), *split, "--json"])
    assert res.exit_code == 0, res.output
    release_id = json.loads(res.output.strip().splitlines()[-1])["release_id"]
    assert runner.invoke(app, ["verify", release_id]).exit_code == 0

    manifest = json.loads((ws.manifests / "datasets" / f"{release_id}.json").read_text())
    assert manifest["task_card"]["task"] == task and manifest["task_card"]["action_semantics"] == "proposal"
    data_file = next(f["path"] for f in manifest["files"] if f["path"].startswith("data/"))
    target = ws.release_dir(release_id) / data_file
    blob = bytearray(target.read_bytes())
    blob[len(blob) // 2] ^= 0x01
    target.chmod(0o644)
    target.unlink()  # the tree is hard links into the object store: break the link, then write
    target.write_bytes(bytes(blob))
    res = runner.invoke(app, ["verify", release_id])
    assert res.exit_code == 1
    assert data_file in res.output

    # the same source data freezes to the same id (and the store is repaired)
    res = runner.invoke(app, ["freeze-dataset", str(tmp_path / "data"), *split, "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output.strip().splitlines()[-1])["release_id"] == release_id
    shutil.rmtree(tmp_path / "data")
