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
    req = SplitRequest(
        split_by=("operator", "calibration_epoch"), test={"operator": ("c",), "calibration_epoch": ("e1",)}
    )
    m = make_splits(groups, req)
    assert m.rule == "held_out"
    test = [ep for ep, g in groups.items() if g == {"operator": "c", "calibration_epoch": "e1"}]
    assert m.episodes["test"] == test
    assert all(
        groups[ep]["operator"] != "c" and groups[ep]["calibration_epoch"] != "e1"
        for ep in m.episodes["train"]
    )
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


def test_default_holdout_is_one_calibration_epoch_with_a_seeded_val():
    groups = grid("abc", ["e0", "e1", "e2"], reps=5)  # 45 episodes
    m = make_splits(groups, SplitRequest())
    assert m.rule == "default_holdout" and m.split_by == ["calibration_epoch"]
    assert m == make_splits(dict(reversed(list(groups.items()))), SplitRequest())
    assert m.held_out == {"test": {"calibration_epoch": ["e0"]}, "val": {}}
    assert not m.excluded
    test_epochs = {groups[e]["calibration_epoch"] for e in m.episodes["test"]}
    train_epochs = {groups[e]["calibration_epoch"] for e in m.episodes["train"]}
    assert test_epochs == {"e0"} and train_epochs == {"e1", "e2"}
    # val: ~10 % of the train-valued episodes, carrying only train values
    assert len(m.episodes["val"]) == round(0.1 * 30)
    assert {groups[e]["calibration_epoch"] for e in m.episodes["val"]} <= train_epochs
    # every operator is in every split: the simulator cannot judge an operator holdout
    assert {groups[e]["operator"] for e in m.episodes["val"]} == {"a", "b", "c"}
    for split in ("train", "test"):
        assert {groups[e]["operator"] for e in m.episodes[split]} == {"a", "b", "c"}
    assert m.group_map == {"calibration_epoch": {"e0": "test", "e1": "train", "e2": "train"}}
    assert "measures fit" in m.purpose["val"] and "generalisation" in m.purpose["test"]
    assert "measures generalisation" in m.description and "picks checkpoints" in m.description
    independent_test(m, groups)


def independent_test(manifest, groups):
    """No split-by value of test is in train or val (val shares train's values by design)."""
    where = split_of(manifest)
    for key in manifest.split_by:
        test = {groups[ep][key] for ep, s in where.items() if s == "test"}
        rest = {groups[ep][key] for ep, s in where.items() if s in ("train", "val")}
        assert not test & rest, (key, test & rest)


def test_val_sample_is_fixed_and_never_empties_train():
    from ilgate.release.splits import val_sample

    assert val_sample([]) == [] and val_sample([4]) == []
    assert len(val_sample([1, 2])) == 1 and val_sample(range(40)) == val_sample(list(reversed(range(40))))
    assert len(val_sample(range(40))) == 4
    strata = {ep: "abc"[ep % 3] for ep in range(60)}
    picked = val_sample(range(60), strata=strata)
    assert len(picked) == 6 and sorted(strata[ep] for ep in picked) == ["a", "a", "b", "b", "c", "c"]


def test_split_by_operator_holds_one_out_and_keeps_val():
    groups = grid("abc", ["e0", "e1", "e2"], reps=2)
    m = make_splits(groups, SplitRequest(split_by=("operator",)))
    assert m.rule == "default_holdout" and list(m.held_out["test"]) == ["operator"]
    assert {groups[e]["operator"] for e in m.episodes["test"]} == {"a"} and m.episodes["val"]
    independent_test(m, groups)


def test_several_split_by_keys_exclude_the_straddlers():
    groups = grid("abc", ["e0", "e1", "e2"], reps=2)
    m = make_splits(groups, SplitRequest(split_by=("operator", "calibration_epoch")))
    assert len(m.excluded) == 8 and "straddle" in m.description
    independent(m.model_copy(update={"episodes": {**m.episodes, "val": []}}), groups)


def test_split_by_init_bin_is_available():
    from ilgate.release.source import EpisodeInfo
    from ilgate.release.splits import split_groups

    infos = {i: EpisodeInfo(groups={"operator": "ab"[i % 2], "calibration_epoch": "e0"}, init_bin=f"x{i % 3}")
             for i in range(12)}
    m = make_splits(split_groups(infos), SplitRequest(split_by=("init_bin",)))
    assert m.split_by == ["init_bin"] and m.held_out["test"] == {"init_bin": ["x0"]}


def test_default_holdout_says_plainly_when_data_is_too_small():
    with pytest.raises(SplitError, match="the data is too small for the default split: 2 episode"):
        make_splits({0: {"operator": "a", "calibration_epoch": "e0"},
                     1: {"operator": "b", "calibration_epoch": "e0"}}, SplitRequest())


def test_a_child_inherits_the_parent_split_and_adds_to_train():
    parent_groups = grid("abc", ["e0", "e1", "e2"], reps=2)
    parent = make_splits(parent_groups, SplitRequest())
    child = dict(parent_groups)
    child[18] = {"operator": "dagger", "calibration_epoch": "e1"}
    m = make_splits(child, SplitRequest(inherit=parent, inherit_from="rel-p"))
    assert m.rule == "inherited" and "rel-p" in m.description
    for split in ("val", "test"):
        assert m.episodes[split] == parent.episodes[split]
    assert m.episodes["train"] == sorted(parent.episodes["train"] + [18])
    child[19] = {"operator": "dagger", "calibration_epoch": "e0"}  # the test epoch: a leak
    with pytest.raises(SplitError, match="split leak: added episode 19 carries calibration_epoch=e0"):
        make_splits(child, SplitRequest(inherit=parent, inherit_from="rel-p"))
    with pytest.raises(SplitError, match="lacks the parent's episode"):
        make_splits({i: g for i, g in parent_groups.items() if i}, SplitRequest(inherit=parent))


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
        make_splits(groups, SplitRequest(split_by=("operator",), splits_file=path))
    # by default a splits file is checked on the default key, the calibration epoch
    with pytest.raises(
        SplitError, match=r"calibration_epoch=e1 is in test \(episodes 1\) and train \(episodes 3\)"
    ):
        make_splits(groups, SplitRequest(splits_file=path))


def test_splits_file_unlisted_episodes_are_excluded(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"0": "train", "1": "test"}))
    m = make_splits({0: {}, 1: {}, 2: {}}, SplitRequest(splits_file=path))
    assert [(x.episode_index, x.reason) for x in m.excluded] == [(2, "not listed in s.json")]
