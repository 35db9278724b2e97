"""Characterization: a fixed tiny run through the whole CLI must give the same ids and metrics.

collect (Lift, 6 scripted episodes, seed 0) -> freeze-dataset -> freeze-processor -> train
(bc and chunked, tiny, 20 steps) -> gate run of chunked against bc, every gate of the default
gate file at tiny sizes, ``--keep-going``. The release id, the processor id and every metric
value, baseline metric and threshold verdict of every gate are compared with
``tests/golden/characterization.json``.

It pins behaviour across refactors: a change that moves code without changing what ilgate
measures keeps this file green. Checkpoint ids hash ilgate's source digest, so they are not
compared; their metrics are.

A change that *means* to change a measured value regenerates the golden file and says why in
its commit message::

    ILGATE_REGENERATE_GOLDEN=1 .venv/bin/python -m pytest tests/test_characterization.py
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ilgate.cli import app

pytestmark = [pytest.mark.sim, pytest.mark.slow]
GOLDEN = Path(__file__).parent / "golden" / "characterization.json"
cli = CliRunner()

TINY_TRAIN = """
[policy]
dim_model = 16
n_heads = 2
dim_feedforward = 32
n_encoder_layers = 1
{extra}

[train]
steps = 20
batch_size = 16
val_every = 10
"""


def _invoke(*args: str) -> dict:
    res = cli.invoke(app, [*args, "--json"])
    assert res.exit_code in (0, 3), (args, res.output)
    return json.loads(res.stdout)


def _tiny_gate_file(path: Path) -> Path:
    text = (Path.cwd() / "gates" / "ladder.toml").read_text()
    text = re.sub(r"^episodes = \d+", "episodes = 1\nhorizon = 30", text, flags=re.M)
    text = re.sub(r"^frames = \d+", "frames = 16", text, flags=re.M)
    text = re.sub(r"^latency_steps = \[[^\]]*\]", "latency_steps = [0, 4]", text, flags=re.M)
    text = re.sub(r"^drop_rates = \[[^\]]*\]", "drop_rates = [0.0, 0.25]", text, flags=re.M)
    text = re.sub(r"^measure_latency = true", "measure_latency = false", text, flags=re.M)
    path.write_text(text)
    return path


def _observed(tmp_path: Path, monkeypatch) -> dict:
    ws = tmp_path / "ws"
    ws.mkdir()
    monkeypatch.chdir(ws)
    assert cli.invoke(app, ["init"]).exit_code == 0
    _invoke("collect", "--task", "lift", "--episodes", "6", "--seed", "0", "--out", str(tmp_path / "lift"))
    release = _invoke("freeze-dataset", str(tmp_path / "lift"))["release_id"]
    processor = _invoke("freeze-processor", "--release", release)["processor_id"]
    ids = {}
    for stage, extra in (("bc", ""), ("chunked", "chunk_size = 4\nn_action_steps = 2")):
        cfg = tmp_path / f"{stage}.toml"
        cfg.write_text(TINY_TRAIN.format(extra=extra))
        ids[stage] = _invoke("train", "--stage", stage, "--release", release, "--processor", processor,
                             "--config", str(cfg), "--no-progress")["checkpoint_id"]
    gate_file = _tiny_gate_file(tmp_path / "tiny.toml")
    run = _invoke("gate", "run", "--checkpoint", ids["chunked"], "--baseline", ids["bc"], "--gates",
                  str(gate_file), "--keep-going")
    report = json.loads((ws / run["report_path"]).read_text())
    gates = {}
    for g in report["gates"]:
        gates[g["gate"]] = {
            "status": g["status"],
            "metrics": g["metrics"],
            "baseline_metrics": g["baseline_metrics"],
            "thresholds": [{k: t.get(k) for k in ("metric", "value", "baseline_value", "verdict")}
                           for t in g["thresholds"]],
        }
    return {"release_id": release, "processor_id": processor, "decision": run["decision"], "gates": gates}


def test_tiny_run_is_unchanged(tmp_path, monkeypatch):
    observed = _observed(tmp_path, monkeypatch)
    if os.environ.get("ILGATE_REGENERATE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(observed, sort_keys=True, indent=1) + "\n")
    golden = json.loads(GOLDEN.read_text())
    assert observed["release_id"] == golden["release_id"]
    assert observed["processor_id"] == golden["processor_id"]
    assert observed["decision"] == golden["decision"]
    assert sorted(observed["gates"]) == sorted(golden["gates"])
    for name, want in golden["gates"].items():
        got = observed["gates"][name]
        assert got["status"] == want["status"], name
        assert sorted(got["metrics"]) == sorted(want["metrics"]), name
        for key, value in want["metrics"].items():
            assert got["metrics"][key] == value, (name, key, got["metrics"][key], value)
        assert got["baseline_metrics"] == want["baseline_metrics"], name
        assert got["thresholds"] == want["thresholds"], name
