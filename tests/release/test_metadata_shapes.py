"""Dataset metadata of the wrong JSON shape (issue 11's tracebacks): one line, exit 1, nothing written."""

from __future__ import annotations

import json

import pytest
from test_release_bad_input import assert_refused

from ilgate.release.manifest import SIDECAR


def _write(path, value):
    path.write_text(json.dumps(value))


@pytest.mark.parametrize("change, message", [
    (lambda d: [d], "meta/info.json: expected a JSON object, got list"),
    (lambda d: {**d, "features": "observation.state"},
     "meta/info.json: features must be an object (name -> dtype, shape, names), got str"),
    (lambda d: {**d, "features": {**d["features"], "action": "float32"}},
     "meta/info.json: feature 'action' must be an object with a dtype and a shape, got 'float32'"),
])
def test_info_json_shapes(cli, ws, dataset, change, message):
    info = dataset / "meta" / "info.json"
    _write(info, change(json.loads(info.read_text())))
    assert_refused(cli, ws, [dataset], f"{dataset / 'meta'}/{message.split('/', 1)[1]}")


@pytest.mark.parametrize("change, message", [
    (lambda d: [d], "expected a JSON object (task_card, episodes), got list"),
    (lambda d: {**d, "episodes": [1, 2]}, "episodes must be an object keyed by episode index, got list"),
    (lambda d: {**d, "episodes": {**d["episodes"], "0": "op_a"}},
     "episode 0 must be an object with a 'groups' object (group key -> value)"),
    (lambda d: {**d, "episodes": {**d["episodes"], "0": {"groups": ["op_a"]}}},
     "episode 0 must be an object with a 'groups' object (group key -> value)"),
])
def test_sidecar_shapes(cli, ws, dataset, change, message):
    sidecar = dataset / SIDECAR
    _write(sidecar, change(json.loads(sidecar.read_text())))
    assert_refused(cli, ws, [dataset], f"{sidecar}: {message}")
