"""FaultProfile from gate-file tables; latency models; deterministic draws."""

from __future__ import annotations

import pytest

from ilgate.errors import ConfigError
from ilgate.runtime import (
    ConstantLatency,
    EmpiricalLatency,
    FaultProfile,
    FaultSampler,
    LogNormalLatency,
    SimClock,
    SpikeLatency,
)


@pytest.mark.parametrize("table, cls", [
    ({"kind": "constant", "seconds": 0.04}, ConstantLatency),
    ({"kind": "lognormal", "median": 0.05, "sigma": 0.4}, LogNormalLatency),
    ({"kind": "spikes", "base": 0.02, "spike": 0.2, "probability": 0.05}, SpikeLatency),
    ({"kind": "empirical", "samples": [0.021, 0.019, 0.054]}, EmpiricalLatency),
])
def test_profile_from_a_gate_table(table, cls):
    p = FaultProfile.from_dict({"control_hz": 50, "request_every": 5, "latency": table, "drop_prob": 0.1})
    assert isinstance(p.latency, cls)
    assert p.control_period == pytest.approx(0.02) and p.request_period == pytest.approx(0.1)


@pytest.mark.parametrize(
    "table, needle",
    [
        ({"control_hz": 0, "request_every": 1}, "control_hz"),
        ({"control_hz": 50, "request_every": 1, "drop_prob": 1.5}, "1.5"),
        ({"control_hz": 50, "request_every": 1, "latency": {"kind": "gamma"}}, "gamma"),
        (
            {"control_hz": 50, "request_every": 1, "latency": {"kind": "empirical", "samples": [0.1, -0.2]}},
            "-0.2",
        ),
        ({"control_hz": 50, "request_every": 1, "bogus": True}, "bogus"),
    ],
)
def test_bad_profile_names_the_value(table, needle):
    with pytest.raises(ConfigError, match="bad fault profile") as e:
        FaultProfile.from_dict(table)
    assert needle in str(e.value)


def _profile(**kw):
    base = dict(control_hz=50, request_every=2, latency={"kind": "lognormal", "median": 0.03, "sigma": 0.8},
                jitter=0.01, drop_prob=0.2, reorder_prob=0.2, duplicate_prob=0.2)
    base.update(kw)
    return FaultProfile.from_dict(base)


def test_draws_are_deterministic_for_a_seed():
    s1, s2, s3 = FaultSampler(_profile(), 7), FaultSampler(_profile(), 7), FaultSampler(_profile(), 8)
    d1 = [s1.draw() for _ in range(50)]
    assert d1 == [s2.draw() for _ in range(50)]
    assert d1 != [s3.draw() for _ in range(50)]


def test_changing_a_probability_does_not_shift_later_draws():
    s_a, s_b = FaultSampler(_profile(drop_prob=0.0), 3), FaultSampler(_profile(drop_prob=0.9), 3)
    assert [s_a.draw().latency for _ in range(30)] == [s_b.draw().latency for _ in range(30)]


def test_draw_ranges():
    s = FaultSampler(_profile(), 1)
    draws = [s.draw() for _ in range(2000)]
    assert all(0 <= d.transport <= 0.01 for d in draws)
    assert all(d.reorder_delay == 0 or 0.04 <= d.reorder_delay <= 0.08 for d in draws)
    assert 0.1 < sum(d.dropped for d in draws) / len(draws) < 0.3
    emp = FaultSampler(_profile(latency={"kind": "empirical", "samples": [0.01, 0.05]}), 0)
    assert {emp.draw().latency for _ in range(100)} == {0.01, 0.05}
    spikes = FaultSampler(
        _profile(latency={"kind": "spikes", "base": 0.01, "spike": 0.1, "probability": 1.0}), 0
    )
    assert spikes.draw().latency == pytest.approx(0.11)


def test_sim_clock():
    c = SimClock(50)
    assert c.domain == "sim" and c.time(10) == pytest.approx(0.2)
