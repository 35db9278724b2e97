"""Every bad input: a one-line `Error: …` naming what and where, exit 1, the store untouched."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from release_helpers import (
    DATA,
    EPISODES,
    edit_json,
    rewrite,
    row_of,
    set_column,
    set_value,
    snapshot,
    vectors,
)


def assert_refused(cli, ws, args, *fragments, code=1):
    before = snapshot(ws)
    result = cli("freeze-dataset", *args)
    assert result.exit_code == code, result.output
    err = result.stderr
    assert err.startswith("Error: ") and err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, err
    assert snapshot(ws) == before
    assert result.stdout == ""
    return err


def test_path_does_not_exist(cli, ws, tmp_path):
    assert_refused(cli, ws, [tmp_path / "nope"], "nope: no such file or directory")


def test_not_a_lerobot_dataset(cli, ws, tmp_path):
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "x.txt").write_text("hello")
    assert_refused(cli, ws, [tmp_path / "plain"], "plain: not a LeRobotDataset (no meta/info.json)")


def test_old_codebase_version(cli, ws, dataset):
    edit_json(dataset / "meta/info.json", lambda d: d.update(codebase_version="v2.1"))
    assert_refused(cli, ws, [dataset], "codebase_version 'v2.1' is not supported")


def test_unreadable_parquet(cli, ws, dataset):
    (dataset / DATA).write_bytes(b"PAR1 not really")
    assert_refused(cli, ws, [dataset], f"{DATA}: not a readable parquet file")


@pytest.mark.parametrize("value, kind", [(np.nan, "NaN"), (np.inf, "Inf"), (-np.inf, "Inf")])
def test_nan_or_inf_in_a_numeric_column(cli, ws, dataset, value, kind):
    set_value(dataset / DATA, "action", 4, 3, 2, value)  # episode 4 is excluded from every split
    assert_refused(cli, ws, [dataset], DATA, f"{kind} in column 'action' at episode 4, frame 3 (component 2)")


def test_nan_in_a_train_episode_and_in_a_scalar_column(cli, ws, dataset):
    set_value(dataset / DATA, "observation.state", 1, 0, 5, np.nan)
    assert_refused(
        cli, ws, [dataset], "NaN in column 'observation.state' at episode 1, frame 0 (component 5)"
    )


def test_nan_in_timestamp(cli, ws, dataset):
    def change(t):
        ts = t.column("timestamp").to_numpy().copy()
        ts[row_of(t, 2, 5)] = np.nan
        return set_column(t, "timestamp", pa.array(ts, pa.float32()))

    rewrite(dataset / DATA, change)
    assert_refused(cli, ws, [dataset], "NaN in column 'timestamp' at episode 2, frame 5")


def test_a_vector_of_the_wrong_length(cli, ws, dataset):
    def change(t):
        x = vectors(t, "action")
        rows = [list(map(float, r)) for r in x]
        rows[row_of(t, 1, 2)] = rows[row_of(t, 1, 2)][:6]
        return set_column(t, "action", pa.array(rows, pa.list_(pa.float32())))

    rewrite(dataset / DATA, change)
    assert_refused(cli, ws, [dataset], "column 'action' has a vector of length 6 at episode 1, frame 2",
                   "meta/info.json declares 7")


def test_a_column_of_the_wrong_vector_length(cli, ws, dataset):
    def change(t):
        x = vectors(t, "observation.environment_state")[:, :3]
        return set_column(t, "observation.environment_state",
                          pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), 3))

    rewrite(dataset / DATA, change)
    assert_refused(cli, ws, [dataset], "column 'observation.environment_state' holds vectors of length 3",
                   "declares 4")


@pytest.mark.parametrize("column", ["observation.environment_state", "timestamp", "phase"])
def test_missing_required_column(cli, ws, dataset, column):
    rewrite(dataset / DATA, lambda t: t.drop_columns([column]))
    assert_refused(cli, ws, [dataset], DATA, f"missing column '{column}' (declared in meta/info.json)")


def test_timestamps_going_backwards(cli, ws, dataset):
    def change(t):
        ts = t.column("timestamp").to_numpy().copy()
        a, b = row_of(t, 1, 3), row_of(t, 1, 4)
        ts[a], ts[b] = ts[b], ts[a]
        return set_column(t, "timestamp", pa.array(ts, pa.float32()))

    rewrite(dataset / DATA, change)
    assert_refused(cli, ws, [dataset], "timestamps go backwards in episode 1, frame 4")


def test_fps_disagreeing_with_timestamps(cli, ws, dataset):
    rewrite(dataset / DATA, lambda t: set_column(t, "timestamp", pc.multiply(t.column("timestamp"),
                                                                             pa.scalar(2.0, pa.float32()))))
    assert_refused(cli, ws, [dataset], "fps 20 in meta/info.json disagrees with the timestamps",
                   "episode 0, frame 1 is 0.1 s after the frame before (10 fps)")


def test_an_empty_episode(cli, ws, dataset):
    rewrite(dataset / DATA, lambda t: t.filter(pc.not_equal(t.column("episode_index"), 5)))
    assert_refused(cli, ws, [dataset], "empty episode 5: listed in meta/episodes but no frames in data/")


def test_an_episode_of_length_zero_in_the_episode_table(cli, ws, dataset):
    def change(t):
        lengths = t.column("length").to_numpy().copy()
        lengths[2] = 0
        return set_column(t, "length", pa.array(lengths))

    rewrite(dataset / EPISODES, change)
    assert_refused(cli, ws, [dataset], "empty episode 2: length 0")


def test_duplicate_episode_index_in_the_data(cli, ws, dataset):
    def change(t):
        ep = t.column("episode_index").to_numpy().copy()
        ep[ep == 2] = 1
        return set_column(t, "episode_index", pa.array(ep))

    rewrite(dataset / DATA, change)
    assert_refused(cli, ws, [dataset], "duplicate episode index 1", "frame_index restarts at 0")


def test_duplicate_episode_index_in_the_episode_table(cli, ws, dataset):
    def change(t):
        ep = t.column("episode_index").to_numpy().copy()
        ep[3] = 2
        return set_column(t, "episode_index", pa.array(ep))

    rewrite(dataset / EPISODES, change)
    assert_refused(cli, ws, [dataset], "duplicate episode index 2: listed twice in meta/episodes")


@pytest.mark.parametrize("args, fragment", [
    (["--split-by", "operatr"], "unknown group key 'operatr' in --split-by; the episodes carry: "
                                "calibration_epoch, init_bin, object, operator, scene"),
    (["--test", "colour=red"], "unknown group key 'colour' in --test"),
    (["--val", "site=x", "--test", "operator=op_a"], "unknown group key 'site' in --val"),
])
def test_unknown_group_key(cli, ws, dataset, args, fragment):
    assert_refused(cli, ws, [dataset, *args], fragment)


def test_split_leak_in_a_splits_file(cli, ws, dataset, tmp_path):
    path = tmp_path / "splits.json"
    path.write_text(json.dumps({str(i): "train" for i in range(11)} | {"11": "test"}))
    assert_refused(cli, ws, [dataset, "--splits", path, "--split-by", "operator"],
                   "split leak in", "splits.json: operator=op_c is in test (episodes 11) "
                   "and train (episodes 2, 5, 8)")


def test_split_leak_in_a_csv_splits_file_on_a_chosen_key(cli, ws, dataset, tmp_path):
    path = tmp_path / "splits.csv"
    path.write_text("episode_index,split\n" + "".join(f"{i},{'test' if i in (0, 4) else 'train'}\n"
                                                      for i in range(12)))
    assert_refused(cli, ws, [dataset, "--splits", path, "--split-by", "scene"],
                   "scene=scene_0 is in test (episodes 0, 4) and train")


def test_too_small_for_the_default_split(cli, ws, dataset, tmp_path):
    groups = tmp_path / "groups.json"
    groups.write_text(json.dumps({str(i): {"calibration_epoch": "solo"} for i in range(12)}))
    assert_refused(cli, ws, [dataset, "--groups", groups], "the data is too small for the default split",
                   "1 calibration_epoch value(s)")


def test_bad_key_value_option_is_a_usage_error(cli, ws, dataset):
    assert_refused(
        cli, ws, [dataset, "--test", "operator"], "--test expects KEY=VALUE, got 'operator'", code=2
    )


def test_groups_file_naming_an_unknown_episode(cli, ws, dataset, tmp_path):
    groups = tmp_path / "groups.csv"
    groups.write_text("episode_index,operator\n99,x\n")
    assert_refused(cli, ws, [dataset, "--groups", groups], "groups.csv: episode 99 is not in the dataset")


def test_failure_after_staging_leaves_store_as_it_was(cli, ws, dataset, ilgate_source):
    # A release already in the store, then a freeze that fails late (a NaN in the last episode).
    assert cli("freeze-dataset", ilgate_source).exit_code == 0
    set_value(dataset / DATA, "sent_action", 11, 7, 0, np.nan)
    assert_refused(cli, ws, [dataset], "NaN in column 'sent_action' at episode 11, frame 7")
