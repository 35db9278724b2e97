"""Chunk: validation names the bad value; arrays are frozen copies; provenance is JSON-ready."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ilgate.errors import IlgateError
from ilgate.runtime import ControllerMode, FallbackKind, ReplacementRule

from .factories import chunk


def test_arrays_are_read_only_copies():
    actions = np.ones((3, 3))
    c = chunk(0, actions=actions)
    actions[0, 0] = 99.0
    assert c.actions[0, 0] == 1.0
    with pytest.raises(ValueError):
        c.actions[0, 0] = 5.0
    with pytest.raises(ValueError):
        c.state[0] = 5.0
    with pytest.raises(AttributeError):
        c.sequence = 3  # frozen


def test_enums_are_coerced_and_fallback_is_read_only():
    c = chunk(0, replacement="replace", fallback={"grasp": "hold"})
    assert c.replacement is ReplacementRule.REPLACE and c.controller_mode is ControllerMode.OSC_POSE_DELTA
    assert c.fallback["grasp"] is FallbackKind.HOLD
    with pytest.raises(TypeError):
        c.fallback["x"] = FallbackKind.HOLD


@pytest.mark.parametrize("kw, needle", [
    (dict(actions=np.zeros(3)), "actions must have 2 dimension(s), got shape (3,)"),
    (dict(actions=np.zeros((0, 3)), action_times=np.zeros(0)), "(K>=1, A>=1)"),
    (dict(action_times=np.array([0.0, 0.1])), "one entry per action row (K=4), got shape (2,)"),
    (dict(action_times=np.array([0.0, 0.2, 0.1, 0.3])), "strictly increasing, got [0.0, 0.2, 0.1, 0.3]"),
    (dict(inference_start=-1.0), "obs_time <= inference_start <= inference_end, got 0.0, -1.0"),
    (dict(max_age=0.0), "max_age must be > 0 s, got 0.0"),
    (dict(sequence=-1), "sequence must be >= 0, got -1"),
    (dict(clock_domain=""), "clock_domain must be named"),
    (dict(max_age=float("inf")), "max_age must be finite"),
    (dict(controller_mode="joint_torque"), "'joint_torque' is not a valid ControllerMode"),
    (dict(fallback={"grasp": "retreat"}), "'retreat' is not a valid FallbackKind"),
])
def test_malformed_chunks_are_refused(kw, needle):
    with pytest.raises(IlgateError) as e:
        chunk(0, **kw)
    assert needle in str(e.value)


def test_digest_and_provenance():
    a, b = chunk(0, state=(1.0, 2.0)), chunk(1, state=(1.0, 2.0))
    assert a.state_digest == b.state_digest and len(a.state_digest) == 64
    assert chunk(2, state=(1.0, 2.5)).state_digest != a.state_digest
    p = a.provenance()
    json.dumps(p)
    assert p["chunk_size"] == 4 and p["action_times"][1] == pytest.approx(0.1) and "actions" not in p
    assert a.expires_at() == 1.0 and a.expires_at(cap=0.3) == 0.3
