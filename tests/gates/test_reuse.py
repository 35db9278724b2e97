"""A resumed ladder reuses a finished gate run: same run id, every check passing, nothing rerun;
anything altered is run again (issue 10: finished rungs and gate runs are reused)."""

from __future__ import annotations

import json

import pytest

from ilgate.gates import GATES
from ilgate.gates.runner import load_inputs, run_gates

from .timing_world import gate_text, world

pytestmark = pytest.mark.sim


class Ran(Exception):
    pass


def _refuse(ctx):
    raise Ran("the gate ran again")


@pytest.fixture()
def first(tmp_path):
    w = world()
    gates = tmp_path / "gates.toml"
    gates.write_text(gate_text("simulation", "seed = 7000000\nepisodes = 2\nhorizon = 20",
                               '[[gate.threshold]]\nmetric = "success_rate"\nlower = 0.0'))
    inputs = load_inputs(w.ws, w.chunked.manifest.checkpoint_id, gate_file=gates)
    return inputs, run_gates(inputs, record=False)


def test_a_finished_run_is_returned_without_running_a_gate(first, monkeypatch):
    inputs, out = first
    monkeypatch.setattr(GATES["simulation"], "run", _refuse)
    again = run_gates(inputs, record=False, reuse=True)
    assert (again.run_id, again.decision, again.decision_path) == (
        out.run_id,
        out.decision,
        out.decision_path,
    )
    # as report.json holds them (canonical floats: 12 significant digits)
    assert [(r.gate, r.status) for r in again.results] == [(r.gate, r.status) for r in out.results]
    a, b = again.results[0].metrics, out.results[0].metrics
    assert a.keys() == b.keys() and all(
        a[k] == pytest.approx(b[k], rel=1e-9) if b[k] is not None else a[k] is None for k in b
    )
    assert again.summaries["simulation"].episodes == out.summaries["simulation"].episodes
    with pytest.raises(Ran):  # without reuse, or for a run to record, it runs
        run_gates(inputs, record=False)


def test_an_altered_run_is_run_again(first, monkeypatch):
    inputs, out = first
    report = json.loads(out.report_path.read_text())
    report["gates"][0]["metrics"]["success_rate"] = 1.0
    out.report_path.write_text(json.dumps(report))
    monkeypatch.setattr(GATES["simulation"], "run", _refuse)
    with pytest.raises(Ran):
        run_gates(inputs, record=False, reuse=True)
