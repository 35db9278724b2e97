"""`ilgate export train-split` (issue 21's remedy): a release's train episodes alone, as a
LeRobotDataset v3 that lerobot reads back, whose meta/stats.json is the train split's, with lineage."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.synthetic import write_so100_dataset
from ilgate.workspace import init_workspace

cli = CliRunner()
CARD = 'action_kind = "joint_position"\nunits = "deg"\ngrippers = ["gripper"]\n'


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    (root / "robot.toml").write_text(CARD)
    ws = init_workspace(root / "ws")
    source = write_so100_dataset(root / "source", 10)
    rel = freeze_dataset(ws, source, FreezeOptions(robot_card=root / "robot.toml"))
    return ws, rel


def test_the_train_split_alone_round_trips_through_lerobot(release, tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ws, rel = release
    monkeypatch.chdir(ws.root)
    out = tmp_path / "train"
    res = cli.invoke(app, ["export", "train-split", rel.release_id, "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    lineage = json.loads(res.stdout.strip().splitlines()[-1])
    train = rel.split_episodes("train")
    assert lineage["release_id"] == rel.release_id and lineage["split"] == "train"
    assert [lineage["episodes"][str(i)] for i in range(len(train))] == sorted(train)
    assert json.loads((out / "meta/ilgate_lineage.json").read_text())["episodes"] == lineage["episodes"]
    ds = LeRobotDataset("ilgate/export", root=out)
    assert ds.meta.total_episodes == len(train) and ds.fps == rel.task_card.fps
    assert ds.meta.features["action"]["names"] == list(rel.task_card.action_names)
    lengths = {e.episode_index: e.length for e in rel.episodes}
    assert ds.meta.total_frames == lineage["frames"] == sum(lengths[e] for e in train)
    # lerobot's own statistics of the export are the release's train-split statistics.
    stats = json.loads((out / "meta/stats.json").read_text())
    for key in ("action", "observation.state"):
        np.testing.assert_allclose(stats[key]["mean"], rel.stats.features[key].mean, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(stats[key]["min"], rel.stats.features[key].min, rtol=1e-6, atol=1e-5)


def test_an_occupied_out_folder_is_one_error_and_nothing_is_written(release, tmp_path, monkeypatch):
    ws, rel = release
    monkeypatch.chdir(ws.root)
    out = tmp_path / "taken"
    out.mkdir()
    (out / "mine.txt").write_text("x")
    res = cli.invoke(app, ["export", "train-split", rel.release_id, "--out", str(out)])
    assert res.exit_code == 2 and res.stderr.startswith("Error: --out")
    assert "not an empty folder" in res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]  # no staging folder left
