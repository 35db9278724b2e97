"""Every registered gate obeys the contract (STYLE: contract tests run over every gate)."""

from __future__ import annotations

import sys

import pytest

from ilgate.gates import GATE_ORDER, GATES, REGISTRY
from ilgate.gates.base import Gate, GateOptions, Metric
from ilgate.report.checklist import ITEM_IDS
from ilgate.report.section import GateSection

# Who a failure goes back to, per gate (seed 004 §5.2, "Return on failure"), in the seed's order.
SEED_OWNERS = {
    "offline": "dataset/processors",
    "sequence_replay": "horizon/aggregation config",
    "simulation": "coverage/model",
    "delay_drop": "client/server contract",
    "shadow": "policy/data",
    "hardware_card": "previous approved checkpoint",
}


def test_registry_is_one_ordered_tuple():
    assert GATE_ORDER == tuple(g.name for g in REGISTRY) == tuple(GATES)
    assert len(GATE_ORDER) == len(set(GATE_ORDER))
    # The registry follows the seed's ladder (offline -> sequence_replay -> simulation -> ...).
    canonical = list(SEED_OWNERS)
    assert [canonical.index(n) for n in GATE_ORDER] == sorted(canonical.index(n) for n in GATE_ORDER)


@pytest.mark.parametrize("name", GATE_ORDER)
def test_gate_contract(name):
    gate = GATES[name]
    assert isinstance(gate, Gate)
    assert gate.name == name
    assert gate.owner == SEED_OWNERS[name]
    assert issubclass(gate.Options, GateOptions)
    gate.Options()  # every option has a default: a gate section may be empty
    assert sys.modules[type(gate).__module__].__doc__, "a gate's module documents its metrics"


@pytest.mark.parametrize("name", GATE_ORDER)
def test_gate_declares_its_metrics_with_units_and_notes(name):
    gate = GATES[name]
    assert gate.metrics and all(
        isinstance(m, Metric) and m.pattern and m.unit and m.note for m in gate.metrics
    )
    assert len(gate.metric_patterns) == len(set(gate.metric_patterns))
    for key in (*gate.headline, *([gate.ladder_metric] if gate.ladder_metric else [])):
        assert gate.knows_metric(key), f"{name} shows {key!r}, which it does not declare"


@pytest.mark.parametrize("name", GATE_ORDER)
def test_gate_declares_checklist_items_and_needs_that_exist(name):
    gate = GATES[name]
    assert set(gate.checklist) | set(gate.supports) <= set(ITEM_IDS)
    assert not set(gate.checklist) & set(gate.supports)
    for needed in gate.needs:
        assert needed in GATES and GATE_ORDER.index(needed) < GATE_ORDER.index(name), needed


@pytest.mark.parametrize("name", GATE_ORDER)
def test_gate_report_section_tolerates_an_empty_result(name):
    section = GATES[name].section({"gate": name, "metrics": {}, "details": {}})
    assert section == GateSection(headline=GATES[name].headline)
