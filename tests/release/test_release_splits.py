"""Split rules on plain group tables (no dataset needed)."""

from __future__ import annotations

import json

import pytest

from ilgate.errors import SplitError, UsageError
from ilgate.release.splits import SplitRequest, make_splits, split_of


def grid(ops, epochs, reps=1, **extra):
    """Every (operator, epoch) pair `reps` times: episode -> groups."""
    out, i = {}, 0
    for _ in range(reps):
        for o in ops:
            for e in epochs:
                out[i] = {"operator": o, "calibration_epoch": e, **extra}
                i += 1
    return out


def independent(manifest, groups):
    where = split_of(manifest)
    for key in manifest.split_by:
        seen = {}
        for ep, split in where.items():
            seen.setdefault(groups[ep][key], set()).add(split)
        assert all(len(s) == 1 for s in seen.values()), (key, seen)


def test_held_out_rule_and_straddle_exclusion():
    groups = grid("abc", ["e0", "e1"])
    req = SplitRequest(split_by=("operator", "calibration_epoch"), test={"operator": ("c",), "calibration_epoch": ("e1",)})
    m = make_splits(groups, req)
    assert m.rule == "held_out"
    test = [ep for ep, g in groups.items() if g == {"operator": "c", "calibration_epoch": "e1"}]
    assert m.episodes["test"] == test
    assert all(groups[ep]["operator"] != "c" and groups[ep]["calibration_epoch"] != "e1" for ep in m.episodes["train"])
    excluded = {x.episode_index: x.reason for x in m.excluded}
    straddler = next(ep for ep, g in groups.items() if g == {"operator": "c", "calibration_epoch": "e0"})
    assert excluded[straddler] == ("straddles: operator=c is held out for test, "
                                   "calibration_epoch=e0 is kept for train")
    assert m.group_map == {"operator": {"a": "train", "b": "train", "c": "test"},
                           "calibration_epoch": {"e0": "train", "e1": "test"}}
    independent(m, groups)


def test_val_and_test_held_out_together():
    groups = grid("abcd", ["x"])
    m = make_splits(groups, SplitRequest(val={"operator": ("b",)}, test={"operator": ("c", "d")}))
    assert m.split_by == ["operator"]  # the keys --val/--test name
    assert [groups[e]["operator"] for e in m.episodes["val"]] == ["b"]
    assert sorted(groups[e]["operator"] for e in m.episodes["test"]) == ["c", "d"]
    assert not m.excluded


def test_split_by_key_without_held_out_values_leaves_test_empty():
    groups = grid("ab", ["e0", "e1"], scene="s")
    with pytest.raises(SplitError, match="the test split is empty: no episode carries a held-out test value"):
        make_splits(groups, SplitRequest(split_by=("operator", "scene"), test={"operator": ("a",)}))


def test_train_empty_is_an_error():
    with pytest.raises(SplitError, match="the train split is empty"):
        make_splits(grid("a", ["e0"]), SplitRequest(test={"operator": ("a",)}))


@pytest.mark.parametrize("req, option", [
    (SplitRequest(split_by=("operatr",)), "--split-by"),
    (SplitRequest(test={"colour": ("red",)}), "--test"),
    (SplitRequest(val={"site": ("x",)}, test={"operator": ("a",)}), "--val"),
])
def test_unknown_group_key(req, option):
    with pytest.raises(SplitError, match=f"unknown group key '.*' in {option}; the episodes carry: "
                                         "calibration_epoch, operator"):
        make_splits(grid("ab", ["e0"]), req)


def test_unknown_held_out_value_and_double_holdout():
    with pytest.raises(SplitError, match="no episode has operator=z"):
        make_splits(grid("ab", ["e0"]), SplitRequest(test={"operator": ("z",)}))
    with pytest.raises(UsageError, match="operator=a is held out for both"):
        make_splits(grid("ab", ["e0"]), SplitRequest(val={"operator": ("a",)}, test={"operator": ("a",)}))


def test_default_holdout_is_deterministic_and_independent():
    groups = grid("abc", ["e0", "e1", "e2"], reps=2)
    m = make_splits(groups, SplitRequest())
    assert m.rule == "default_holdout" and m.split_by == ["operator", "calibration_epoch"]
    assert m == make_splits(dict(reversed(list(groups.items()))), SplitRequest())
    assert m.episodes["train"] and m.episodes["test"]
    assert {k: len(v) for k, v in m.held_out["test"].items()} == {"operator": 1, "calibration_epoch": 1}
    assert "val is empty" in m.description  # 3x3 independent: a val pair would gut train
    independent(m, groups)


def test_default_holdout_takes_val_when_train_can_afford_it():
    # operator and epoch move together, so holding out a pair costs few episodes.
    groups = {i: {"operator": "abcd"[i % 4], "calibration_epoch": f"e{i % 4}"} for i in range(16)}
    m = make_splits(groups, SplitRequest())
    assert m.episodes["val"] and m.episodes["test"] and len(m.episodes["train"]) == 8
    assert "val holds out" in m.description and not m.excluded
    independent(m, groups)


def test_default_holdout_says_plainly_when_data_is_too_small():
    with pytest.raises(SplitError, match="the data is too small for the default split: 2 episode"):
        make_splits({0: {"operator": "a", "calibration_epoch": "e0"},
                     1: {"operator": "a", "calibration_epoch": "e1"}}, SplitRequest())


def test_random_80_10_10_without_group_keys():
    m = make_splits({i: {} for i in range(20)}, SplitRequest())
    assert m.rule == "random_80_10_10" and m.seed == 0
    assert [len(m.episodes[s]) for s in ("train", "val", "test")] == [16, 2, 2]
    assert m == make_splits({i: {} for i in range(20)}, SplitRequest())
    with pytest.raises(SplitError, match="too small to split: 1 episode"):
        make_splits({0: {}}, SplitRequest())


def test_splits_file_json_and_csv(tmp_path):
    groups = {i: {"operator": "abc"[i], "calibration_epoch": f"e{i}"} for i in range(3)}
    as_json = tmp_path / "s.json"
    as_json.write_text(json.dumps({"train": [0, 1], "test": [2]}))
    m = make_splits(groups, SplitRequest(splits_file=as_json))
    assert m.rule == "splits_file" and m.episodes == {"train": [0, 1], "val": [], "test": [2]}
    as_csv = tmp_path / "s.csv"
    as_csv.write_text("episode_index,split\n0,train\n1,val\n2,test\n")
    m = make_splits(groups, SplitRequest(split_by=("operator",), splits_file=as_csv))
    assert m.episodes == {"train": [0], "val": [1], "test": [2]}


def test_splits_file_leak_names_key_value_and_episodes(tmp_path):
    groups = grid("ab", ["e0", "e1"])  # 0:(a,e0) 1:(a,e1) 2:(b,e0) 3:(b,e1)
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"0": "train", "1": "test", "2": "train", "3": "train"}))
    with pytest.raises(SplitError, match=r"split leak in .*s.json: operator=a is in test \(episodes 1\) "
                                         r"and train \(episodes 0\)"):
        make_splits(groups, SplitRequest(splits_file=path))


def test_splits_file_unlisted_episodes_are_excluded(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"0": "train", "1": "test"}))
    m = make_splits({0: {}, 1: {}, 2: {}}, SplitRequest(splits_file=path))
    assert [(x.episode_index, x.reason) for x in m.excluded] == [(2, "not listed in s.json")]
