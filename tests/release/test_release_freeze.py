"""freeze-dataset / verify / show through the CLI, on real LeRobotDatasets."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pandas as pd
import pytest
from release_helpers import DATA, set_value, snapshot

from ilgate.errors import IntegrityError
from ilgate.release.freeze import load_release, verify_release
from ilgate.release.store import blob_path


def freeze(cli, *args) -> str:
    result = cli("freeze-dataset", *args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)["release_id"]


def writable(path):
    os.chmod(path, stat.S_IRUSR | stat.S_IWUSR)  # blobs are read-only; a tamperer makes them writable


def test_freeze_writes_manifest_blobs_and_a_lerobot_tree(cli, ws, dataset):
    result = cli("freeze-dataset", dataset)
    assert result.exit_code == 0, result.output
    rid = result.stdout.strip()
    assert rid.startswith("rel-") and len(rid) == 20
    manifest, root = load_release(ws, rid)
    assert ws.manifest_path("datasets", rid).is_file()
    assert manifest.computed_id() == rid
    assert {f.path for f in manifest.files} >= {DATA, "meta/info.json", "meta/ilgate.json"}
    for entry in manifest.files:
        blob = blob_path(ws, entry.sha256)
        assert blob.is_file() and blob.stat().st_size == entry.size
        assert os.path.samefile(blob, root / entry.path)  # the tree is hard links into objects/
    assert manifest.task_card.task == "lift" and manifest.task_card.action_key == "action"
    assert manifest.episode(0).groups["operator"] == "op_a" and manifest.episode(3).success is False
    assert not list(ws.scratch().iterdir())  # staging cleaned up

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/release", root=root, episodes=manifest.split_episodes("train"))
    assert ds.num_episodes == len(manifest.split_episodes("train"))


def test_verify_ok_then_tamper_one_byte(cli, ws, dataset):
    rid = freeze(cli, dataset)
    ok = cli("verify", rid)
    assert ok.exit_code == 0 and "intact" in ok.stdout
    path = ws.release_dir(rid) / DATA
    writable(path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    bad = cli("verify", rid)
    assert bad.exit_code == 1
    assert f"changed: {DATA}" in bad.stdout
    assert bad.stderr.startswith("Error: release ") and DATA in bad.stderr and bad.stderr.count("\n") == 1
    # Re-freezing the untouched source repairs the store and yields the same id.
    assert freeze(cli, dataset) == rid
    assert cli("verify", rid).exit_code == 0


def test_verify_names_extra_and_missing_files(cli, ws, dataset):
    rid = freeze(cli, dataset)
    root = ws.release_dir(rid)
    (root / "notes.txt").write_text("not part of the release")
    (root / "meta" / "stats.json").unlink()
    result = cli("verify", rid, "--json")
    assert result.exit_code == 1
    payload = json.loads(result.stdout)
    assert payload["ok"] is False
    assert "extra: notes.txt" in payload["problems"] and "missing: meta/stats.json" in payload["problems"]
    load_release(ws, rid)  # loading verifies nothing unless asked
    with pytest.raises(IntegrityError, match="is damaged: missing: meta/stats.json; extra: notes.txt"):
        load_release(ws, rid, verify=True)


def test_verify_detects_an_edited_manifest(cli, ws, dataset):
    rid = freeze(cli, dataset)
    path = ws.manifest_path("datasets", rid)
    data = json.loads(path.read_text())
    data["splits"]["episodes"]["train"].append(data["splits"]["episodes"]["test"][0])
    path.write_text(json.dumps(data))
    result = cli("verify", rid)
    assert result.exit_code == 1 and "content does not match its id" in result.stdout


def test_same_data_same_id_and_changes_change_it(cli, ws, dataset, tmp_path):
    rid = freeze(cli, dataset)
    before = snapshot(ws)
    assert freeze(cli, dataset) == rid
    assert snapshot(ws) == before  # nothing new, nothing rewritten
    # Another copy of the same bytes at another path: the id never depends on the path.
    other = tmp_path / "elsewhere"
    os.rename(dataset, other)
    assert freeze(cli, other) == rid
    # A different split of the same data.
    split = freeze(cli, other, "--test", "operator=op_b", "--test", "calibration_epoch=epoch_2")
    assert split != rid
    # One value of the data changed.
    set_value(other / DATA, "observation.state", 1, 2, 0, 0.123)
    assert freeze(cli, other) not in (rid, split)


def test_parent_is_recorded(cli, ws, dataset):
    rid = freeze(cli, dataset)
    child = freeze(
        cli, dataset, "--parent", rid[:8], "--test", "operator=op_b", "--test", "calibration_epoch=epoch_2"
    )
    assert load_release(ws, child)[0].parent == rid
    missing = cli("freeze-dataset", dataset, "--parent", "rel-ffff")
    assert missing.exit_code == 1 and "no dataset 'rel-ffff'" in missing.stderr


def test_train_only_statistics(cli, ws, dataset):
    manifest, root = load_release(ws, freeze(cli, dataset))
    frames = pd.read_parquet(root / DATA)
    train = frames[frames.episode_index.isin(manifest.split_episodes("train"))]
    for key in ("observation.state", "action", "observation.environment_state"):
        st = manifest.stats.features[key]
        x = np.stack(train[key].to_numpy()).astype(np.float64)
        assert st.count == len(x)
        np.testing.assert_allclose(st.mean, x.mean(0), atol=1e-6)
        np.testing.assert_allclose(st.std, np.maximum(x.std(0), manifest.stats.std_floor), rtol=1e-5)
        np.testing.assert_allclose(st.min, x.min(0))
        np.testing.assert_allclose(st.q01, np.quantile(x, 0.01, axis=0), atol=1e-6)
        np.testing.assert_allclose(st.q99, np.quantile(x, 0.99, axis=0), atol=1e-6)
    # lerobot's meta/stats.json covers every episode: the statistics the release closes out.
    lerobot_all = json.loads((root / "meta" / "stats.json").read_text())
    ours = np.asarray(manifest.stats.features["observation.state"].mean)
    assert np.abs(ours - np.asarray(lerobot_all["observation.state"]["mean"])).max() > 0.05
    assert set(manifest.stats.features) == {"observation.state", "observation.environment_state", "action",
                                            "sent_action", "projection_active"}  # not phase, not timestamp


def test_foreign_dataset_with_groups_file(cli, ws, foreign_source, tmp_path):
    groups = tmp_path / "groups.csv"
    rows = ["episode_index,site,operator,success"] + [
        f"{i},{'north' if i < 4 else 'south'},{'ann' if i % 2 else 'bob'},{'true' if i != 2 else 'false'}"
        for i in range(6)]
    groups.write_text("\n".join(rows) + "\n")
    rid = freeze(cli, foreign_source, "--groups", groups, "--action-key", "act",
                 "--split-by", "site", "--test", "site=south")
    manifest, _ = load_release(ws, rid)
    card = manifest.task_card
    assert (card.action_key, card.state_key, card.env_state_key, card.fps) == (
        "act",
        "observation.qpos",
        None,
        10,
    )
    assert card.task == "push" and card.action_semantics == "unknown"
    assert manifest.splits.rule == "held_out"
    assert manifest.split_episodes("test") == [4, 5] and manifest.split_episodes("train") == [0, 1, 2, 3]
    assert manifest.episode(2).success is False and manifest.episode(1).groups == {
        "operator": "ann",
        "site": "north",
    }
    assert set(manifest.stats.features) == {"observation.qpos", "act"}
    assert verify_release(ws, rid) == []


def test_foreign_dataset_without_groups_gets_80_10_10(cli, ws, foreign_source):
    manifest, _ = load_release(ws, freeze(cli, foreign_source, "--action-key", "act"))
    assert manifest.splits.rule == "random_80_10_10" and manifest.splits.seed == 0
    sizes = {s: len(manifest.split_episodes(s)) for s in ("train", "val", "test")}
    assert sizes == {"train": 4, "val": 1, "test": 1}


def test_foreign_dataset_needs_its_action_key(cli, ws, foreign_source):
    result = cli("freeze-dataset", foreign_source)
    assert result.exit_code == 1
    assert (
        "the action feature 'action' is not a float feature" in result.stderr
        and "--action-key" in result.stderr
    )


def test_show_prints_splits_groups_and_statistics(cli, ws, dataset):
    rid = freeze(cli, dataset, "--split-by", "operator,calibration_epoch")
    result = cli("show", rid[:10])
    assert result.exit_code == 0, result.output
    for text in ("Episodes per split", "operator", "op_a", "Train-only statistics", "observation.state",
                 "Excluded episodes", "straddles", "Episodes per source", "val: measures fit"):
        assert text in result.stdout
    payload = json.loads(cli("show", rid, "--json").stdout)
    assert payload["release_id"] == rid and payload["splits"]["test"]["episodes"] == 1
    assert payload["lineage"] == [] and "generalisation" in payload["purpose"]["test"]


def test_show_walks_the_lineage(cli, ws, dataset):
    parent = freeze(cli, dataset)
    child = freeze(cli, dataset, "--parent", parent, "--split-by", "operator")
    payload = json.loads(cli("show", child, "--json").stdout)
    assert payload["parent"] == parent and payload["lineage"] == [parent]
    assert f"parent {parent}" in cli("show", child).stdout


@pytest.mark.parametrize("command", [["verify", "rel-0000"], ["show", "rel-0000"]])
def test_unknown_release(cli, ws, command):
    result = cli(*command)
    assert result.exit_code == 1 and result.stderr.startswith("Error: no dataset 'rel-0000'")
