"""Every registered gate obeys the contract (STYLE: contract tests run over every gate)."""

from __future__ import annotations

import sys

import pytest

from ilgate.gates import GATE_ORDER, GATES
from ilgate.gates.base import OWNERS, Gate, GateOptions
from ilgate.report.plots import GATE_PLOTS


def test_registry_and_order_agree():
    assert set(GATE_ORDER) == set(GATES)
    assert len(GATE_ORDER) == len(set(GATE_ORDER))
    # GATE_ORDER follows the seed's ladder (offline -> sequence_replay -> simulation -> ...).
    canonical = list(OWNERS)
    assert [canonical.index(n) for n in GATE_ORDER] == sorted(canonical.index(n) for n in GATE_ORDER)


@pytest.mark.parametrize("name", GATE_ORDER)
def test_gate_contract(name):
    gate = GATES[name]
    assert isinstance(gate, Gate)
    assert gate.name == name
    assert gate.owner == OWNERS[name]  # who a failure returns to, per seed 004 §5.2
    assert issubclass(gate.Options, GateOptions)
    gate.Options()  # every option has a default: a gate section may be empty
    assert gate.metric_patterns and all(isinstance(p, str) for p in gate.metric_patterns)
    assert sys.modules[type(gate).__module__].__doc__, "a gate's module documents its metrics"


@pytest.mark.parametrize("name", GATE_ORDER)
def test_gate_has_report_figures(name):
    assert name in GATE_PLOTS
    assert GATE_PLOTS[name]({"gate": name, "metrics": {}, "details": {}}) == []  # tolerates an empty result
