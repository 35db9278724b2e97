"""A bare workspace and an in-process runner (every bad-input case fails before any data
exists), and, for the readers' tests, a workspace with a real release and a decision."""

from __future__ import annotations

import json
import tomllib

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.gates import runner
from ilgate.release.freeze import freeze_dataset
from ilgate.release.manifest import SIDECAR
from ilgate.release.synthetic import write_ilgate_dataset
from ilgate.workspace import default_gate_text, init_workspace

from ..gates.fakes import ladder_text, make_inputs, registry


@pytest.fixture
def ws(tmp_path, monkeypatch):
    """A fresh workspace (init only), and the current folder inside it."""
    root = tmp_path / "ws"
    root.mkdir()
    monkeypatch.chdir(root)
    monkeypatch.delenv("ILGATE_STORE", raising=False)
    return init_workspace(root)


@pytest.fixture
def cli():
    runner = CliRunner()

    def run(*args):
        return runner.invoke(app, [str(a) for a in args])

    return run


# ---- a workspace with a real release, processor and a (fake-gated) decision ----------------
@pytest.fixture(scope="session")  # built once for the fuzz and the hostile-input tests; each restores it
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    source = write_ilgate_dataset(root / "source", n_episodes=6)
    ws = init_workspace(root / "ws")
    rid = freeze_dataset(ws, source).release_id
    runs = init_workspace(root / "runs")  # the decision, made by the runner over fake gates
    gates = registry()
    out = runner.run_gates(make_inputs(runs, ladder_text(), gates), registry=gates)
    return {"ws": ws, "source": source, "rid": rid, "runs": runs, "decision": out.decision_path,
            "manifest": json.loads(ws.manifest_path("datasets", rid).read_text()),
            "info": json.loads((source / "meta" / "info.json").read_text()),
            "sidecar": json.loads((source / SIDECAR).read_text()),
            "gates": tomllib.loads(default_gate_text()),
            "decision_doc": json.loads(out.decision_path.read_text()),
            "decision_text": out.decision_path.read_text()}
