"""delay_drop: closed-loop robosuite through the chunk pipeline under a small fault grid."""

from __future__ import annotations

import json

import pytest

import ilgate.gates.delay_drop as delay_drop
from ilgate.errors import ConfigError
from ilgate.gates import GATES
from ilgate.gates.config import parse_gate_text
from ilgate.verdicts import GateStatus

from .timing_world import context, gate_text, world

pytestmark = pytest.mark.sim
GATE = GATES["delay_drop"]
GRID = "episodes = 1\nhorizon = 30\nlatency_steps = [0, 3]\ndrop_rates = [0.0, 0.5]"


@pytest.fixture(scope="module")
def chunked():
    ctx = context("delay_drop", GRID)
    return ctx, GATE.measure(ctx)


def test_grid_metrics_and_the_invariant(chunked):
    ctx, run = chunked
    r = run.result
    m, profiles = r.metrics, r.details["profiles"]
    # what the hardware card reads of it: the same profiles, typed
    assert [
        (p.latency_steps, p.drop_rate, p.in_budget, p.deadline_miss_rate) for p in run.summary.profiles
    ] == [
        (p["latency_steps"], p["drop_rate"], p["in_budget"], p["deadline_miss_rate"])
        for p in profiles.values()
    ]
    assert r.status == GateStatus.PASS and r.owner == "client/server contract"
    assert sorted(profiles) == ["lat0_drop00", "lat0_drop50", "lat3_drop00", "lat3_drop50"]
    assert m["invariant_violations"] == 0 and m["ticks_checked"] == 4 * 30
    for cell in profiles:
        for key in ("success_rate", "deadline_miss_rate", "stale_rejections", "underrun_rate",
                    "fallback_activations", "action_age_p95_s", "invariant_violations"):
            assert f"{key}.{cell}" in m, (key, cell)
    # K=4, H_e=2: in budget up to the deadline, H_e ticks (also the two ticks K=4 can absorb).
    assert profiles["lat0_drop00"]["in_budget"] and not profiles["lat3_drop00"]["in_budget"]
    assert m["deadline_miss_rate.lat0_drop00"] == 0 and m["deadline_miss_rate.lat3_drop00"] == 1.0
    assert m["action_age_max_s.lat3_drop00"] == pytest.approx(0.15)  # rows 3 ticks old are the only ones left
    assert m["underrun_rate.lat3_drop00"] > m["underrun_rate.lat0_drop00"]
    assert m["underrun_rate.lat0_drop50"] > m["underrun_rate.lat0_drop00"]  # lost chunks leave gaps
    assert "never executed" in r.evidence["no_expired_chunk"]
    assert "deadline misses" in r.evidence["reported_together"]


def test_measured_latency_stays_outside_the_hash(chunked):
    ctx, run = chunked
    r = run.result
    measured = ctx.artifacts_dir / delay_drop.MEASURED_FILE
    data = json.loads(measured.read_text())
    assert data["summary"]["n"] > 0 and data["summary"]["p50_s"] > 0
    assert [a.name for a in r.artifacts] == ["profiles"]  # the wall-clock file is not a hashed artifact
    assert not any(k.startswith(("latency", "measured", "inference")) for k in r.metrics)
    again = GATE.measure(context("delay_drop", GRID)).result
    assert again.metrics == r.metrics and again.details == r.details


def test_plain_bc_cannot_absorb_latency():
    r = GATE.measure(
        context(
            "delay_drop",
            "episodes = 1\nhorizon = 20\nlatency_steps = [1]\ndrop_rates = [0.0]\nmeasure_latency = false",
            candidate=world().bc,
        )
    ).result
    p = r.details["profiles"]["lat1_drop00"]
    assert p["in_budget"] and p["deadline_miss_rate"] == 0  # one tick is inside a one-step policy's deadline
    # Not stale (the max age is H_e = 1 tick, not K - 1 = 0), but its one row was for the tick it observed.
    assert p["underrun_rate"] == 1.0 and p["rejections"] == {"exhausted": p["delivered"]}
    assert (
        r.details["contract"]["max_age_steps"] == 1 and r.details["contract"]["absorbable_latency_steps"] == 0
    )
    assert r.metrics["invariant_violations"] == 0 and r.status == GateStatus.PASS


def test_a_violation_fails_the_gate_whatever_the_thresholds(monkeypatch):
    real = delay_drop.rollout

    def broken(*args, **kwargs):
        ep = real(*args, **kwargs)
        ep.run.violations.append("t=0.1: chunk 'x' executed after it was dropped (stale)")
        return ep

    monkeypatch.setattr(delay_drop, "rollout", broken)
    r = GATE.measure(
        context(
            "delay_drop",
            "episodes = 1\nhorizon = 5\nlatency_steps = [0]\ndrop_rates = [0.0]\nmeasure_latency = false",
        )
    ).result
    assert r.status == GateStatus.FAIL and r.thresholds == []
    assert r.reason.startswith("hard invariant: 1 executed action")
    assert "EXECUTED" in r.evidence["no_expired_chunk"]


def test_grid_validation_names_the_bad_value():
    with pytest.raises(ConfigError, match="latency_steps must be distinct and >= 0"):
        parse_gate_text(gate_text("delay_drop", "latency_steps = [2, 2]"))
    with pytest.raises(ConfigError, match=r"drop_rates must be distinct and in \[0, 1\)"):
        parse_gate_text(gate_text("delay_drop", "drop_rates = [1.0]"))
    with pytest.raises(ConfigError, match="does not report"):
        parse_gate_text(
            gate_text("delay_drop", "", '[[gate.threshold]]\nmetric = "succes_rate"\nlower = 0.5')
        )
