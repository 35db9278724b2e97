"""The tracked run's key and value rules (ilgate.tracking.record), checked against MLflow's own
validators where MLflow is installed."""

from __future__ import annotations

import pytest

from ilgate.tracking.record import (
    MAX_KEY,
    MAX_PARAM_VALUE,
    TrackedRun,
    metric_value,
    param_value,
    tracking_keys,
)
from ilgate.tracking.wandb_run import wandb_id

HOSTILE = ["offline.action_l1", "a:b", "a_b", "a//b/./c/../d", "/lead/", "..", "épaule.dim.wrist roll",
           "success_rate.bin.x0y1", "x" * 300, "y" * 249 + ":", "tab\there", ""]


def test_names_that_fit_are_kept_and_the_others_follow_the_rule():
    keys = tracking_keys(HOSTILE)
    assert keys["offline.action_l1"] == "offline.action_l1"
    assert keys["success_rate.bin.x0y1"] == "success_rate.bin.x0y1"
    assert keys["a//b/./c/../d"] == "a/b/c/__/d" and keys["/lead/"] == "lead" and keys[".."] == "__"
    assert keys["épaule.dim.wrist roll"] == "_paule.dim.wrist roll" and keys["tab\there"] == "tab_here"
    assert keys[""] == "_"
    # "a:b" would land on "a_b", which another name holds as it is: it moves aside, by its own digest
    assert keys["a_b"] == "a_b" and keys["a:b"].startswith("a_b_") and len(keys["a:b"]) == 12
    assert len(keys["x" * 300]) == MAX_KEY and keys["x" * 300] != "x" * MAX_KEY
    assert len(set(keys.values())) == len(HOSTILE)  # no two names on one key
    assert tracking_keys(reversed(HOSTILE)) == keys  # deterministic, whatever the order


def test_every_key_passes_mlflows_own_validators():
    validation = pytest.importorskip("mlflow.utils.validation")
    for key in tracking_keys(HOSTILE).values():
        validation._validate_param_name(key)
        validation._validate_metric_name(key)
        validation._validate_tag_name(key)
        assert len(key) <= validation.MAX_ENTITY_KEY_LENGTH


def test_values():
    long = "z" * 600
    cut = param_value(long)
    assert len(cut) == MAX_PARAM_VALUE and cut.startswith("z" * 400) and cut.endswith("[600 chars, sha256 "
                                                                                      f"{cut[-17:-1]}]")
    assert param_value(long) == cut and param_value(long + "!") != cut
    assert param_value({"b": [1, 2], "a": None}) == '{"a":null,"b":[1,2]}' and param_value(True) == "true"
    assert param_value("plain") == "plain" and param_value(0.003) == "0.003"
    assert [metric_value(v) for v in (None, float("nan"), float("inf"), True, 3, "1")] == [None, None, None,
                                                                                         1.0, 3.0, None]


def test_the_digest_covers_what_a_tracker_holds_and_not_the_start_time():
    run = TrackedRun(key="run-1", kind="gate_run", name="run-1", started_at="2026-01-01T00:00:00+00:00",
                     params={"p": "1"}, metrics={"m": 0.5}, curves={"train/loss": [(1, 1.0), (2, 0.5)]},
                     tags={"ilgate.verdict": "promote"}, labels=["promote"], artifacts=[])
    assert run.model_copy(update={"started_at": None}).digest == run.digest
    assert run.model_copy(update={"metrics": {"m": 0.25}}).digest != run.digest
    assert run.model_copy(update={"curves": {"train/loss": [(1, 1.0)]}}).digest != run.digest


def test_wandb_ids():
    assert wandb_id("run-1f2e") == "run-1f2e"
    assert wandb_id("ladder-ab/chunked+dagger/seed0") == "ladder-ab-chunked_dagger-seed0"
    assert len(wandb_id("ladder-ab/" + "r" * 100)) == 64
