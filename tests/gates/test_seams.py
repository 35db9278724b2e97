"""The seams a new gate plugs into, exercised by gates this file defines and registers for one test:
its Options model (read with ``ctx.options_for``), its typed Summary (built by ``summarize`` from
its own artifacts, handed by the runner to the gates that ``need`` it, fresh or reused), and the
gate file's typed option updates (``GateFile.with_options``). Nothing in the runner names them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ilgate.errors import ConfigError, IlgateError
from ilgate.gates import GATES
from ilgate.gates.base import Gate, GateOptions, GateSummary, Metric, RunContext
from ilgate.gates.config import parse_gate_text
from ilgate.gates.runner import run_gates
from ilgate.verdicts import GateResult, GateStatus

from .fakes import make_inputs, make_workspace


class CounterOptions(GateOptions):
    episodes: int = 3
    seed: int = 100
    bonus: int = 0


class CounterSummary(GateSummary):
    total: int
    seeds: tuple[int, ...]


class CounterGate(Gate):
    """Counts its seeds (plus ``bonus``) and leaves the count for the gates after it."""

    name = "counter"
    owner = "counting"
    Options = CounterOptions
    Summary = CounterSummary
    metrics = (Metric("total", "count", "seeds counted"),)

    def run(self, ctx: RunContext) -> GateResult:
        opts = ctx.options_for(CounterOptions)
        total = len(ctx.seeds) + opts.bonus
        art = ctx.write_artifact("counts", {"total": total, "seeds": list(ctx.seeds)})
        return self.result(ctx, {"total": total}, artifacts=[art])

    def summarize(self, result: GateResult, artifacts_dir: Path) -> CounterSummary | None:
        counts = json.loads((artifacts_dir / "counts.json").read_text(encoding="utf-8"))
        return CounterSummary(total=counts["total"], seeds=tuple(counts["seeds"]))


class ReaderGate(Gate):
    """Reports what the counter's summary told it."""

    name = "reader"
    owner = "reading"
    needs = ("counter",)
    metrics = (Metric("seen", "count", "the counter's total, as its summary gave it"),)

    def __init__(self) -> None:
        self.received: list[CounterSummary | None] = []

    def run(self, ctx: RunContext) -> GateResult:
        got = ctx.summary("counter", CounterSummary)
        self.received.append(got)
        return self.result(ctx, {"seen": got.total if got else -1})


GATE_FILE = """
[ladder]
name = "seams"
allow_first_approval = true

[[gate]]
name = "counter"
bonus = 2
  [[gate.threshold]]
  metric = "total"
  lower = 1

[[gate]]
name = "reader"
  [[gate.threshold]]
  metric = "seen"
  lower = 10
"""  # the reader fails, so the run is a reject: reusable unrecorded (a promotion is always run afresh)


@pytest.fixture()
def registered(monkeypatch):
    """The two gates in the gates' registry for this test only."""
    counter, reader = CounterGate(), ReaderGate()
    monkeypatch.setitem(GATES, counter.name, counter)
    monkeypatch.setitem(GATES, reader.name, reader)
    return counter, reader


def test_a_dependent_gets_the_typed_summary_fresh_and_reused(tmp_path, registered, monkeypatch):
    counter, reader = registered
    inputs = make_inputs(make_workspace(tmp_path / "ws"), GATE_FILE, GATES)
    out = run_gates(inputs, record=False)
    assert [(r.gate, r.status) for r in out.results] == [
        ("counter", GateStatus.PASS),
        ("reader", GateStatus.FAIL),
    ]
    seeds = tuple(range(100, 103))  # three held-out seeds from 100 (the fake release used 0, 1, 2, 5)
    expected = CounterSummary(total=5, seeds=seeds)
    assert reader.received == [expected]
    assert out.results[1].metrics["seen"] == 5
    assert out.summary("counter", CounterSummary) == expected

    def refuse(ctx: RunContext) -> GateResult:
        raise AssertionError("a reused run ran a gate")

    monkeypatch.setattr(counter, "run", refuse)
    monkeypatch.setattr(reader, "run", refuse)
    again = run_gates(inputs, record=False, reuse=True)
    assert (again.run_id, again.decision) == (out.run_id, "reject")
    assert again.summary("counter", CounterSummary) == expected  # from the kept artifacts, by the same hook


def test_a_summary_of_another_type_breaks_the_gate_contract(tmp_path, registered, monkeypatch):
    counter, _ = registered
    monkeypatch.setattr(counter, "summarize", lambda result, artifacts_dir: GateSummary())
    inputs = make_inputs(make_workspace(tmp_path / "ws"), GATE_FILE, GATES)
    with pytest.raises(
        IlgateError, match="summarize\\(\\) returned a GateSummary, it declares Summary = CounterSummary"
    ):
        run_gates(inputs, record=False)


def test_typed_option_updates(registered):
    gate_file = parse_gate_text(GATE_FILE)
    assert gate_file.gate("counter").options_as(CounterOptions).bonus == 2
    bumped = gate_file.with_options({CounterOptions: {"bonus": 7}})
    assert bumped.gate("counter").options_as(CounterOptions) == CounterOptions(bonus=7)
    assert bumped.gate("reader").options == gate_file.gate("reader").options
    with pytest.raises(
        ConfigError, match="CounterOptions has no option 'bonsu' \\(it has: episodes, seed, bonus\\)"
    ):
        gate_file.with_options({CounterOptions: {"bonsu": 7}})
    with pytest.raises(ConfigError, match="gate counter: bonus"):
        gate_file.with_options({CounterOptions: {"bonus": "many"}})
    with pytest.raises(
        ConfigError, match="gate 'reader' has GateOptions options, not the CounterOptions asked for"
    ):
        gate_file.gate("reader").options_as(CounterOptions)
