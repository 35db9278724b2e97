"""The hard invariant: no executed action ever comes from an expired or rejected chunk.

Three layers: the monitor flags each kind of violation it is built for; it catches a deliberately
broken executor; and a hypothesis property test tries random fault schedules against the real
one (a few hundred here; benchmarks/soak_invariant.py runs >= 10,000).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ilgate.runtime import ActionSource, ChunkExecutor, ExecutedAction, InvariantMonitor
from ilgate.runtime.clock import TIME_EPS
from ilgate.runtime.testing import Schedule, run_schedule

from .factories import chunk, executor, tick

# ---- the monitor flags what it should --------------------------------------------------------


def _exec(time, action, chunk_ids=("c0",), rows=(0,), weights=(1.0,), age=0.0, source=ActionSource.CHUNK):
    return ExecutedAction(
        time,
        np.asarray(action, dtype=float),
        source,
        chunk_ids,
        (0,) * len(chunk_ids),
        rows,
        weights,
        age,
        None,
    )


def _monitor_with(c, accepted=True):
    ex = executor()
    mon = InvariantMonitor(ex)
    mon.register(c)
    if accepted:
        assert ex.submit(c, c.obs_time).accepted
    return ex, mon


def test_honest_record_passes():
    c = chunk(0)
    ex, mon = _monitor_with(c)
    assert mon.check(tick(ex, 0.0)) == []


@pytest.mark.parametrize("record, needle", [
    (_exec(0.0, [9.0, 9.0, 9.0]), "is not what its provenance gives"),
    (_exec(0.2, [1.0, 1.0, 0.5], age=0.2), "row 0 was intended for t=0.0"),
    (_exec(2.0, [1.0, 3.0, 0.5], rows=(2,), age=2.0), "executed at age"),
    (_exec(0.0, [1.0, 1.0, 0.5], age=0.5), "reported age 0.5"),
    (_exec(0.0, [1.0, 1.0, 0.5], chunk_ids=("ghost",)), "never registered"),
    (_exec(0.0, [0.3, 0.0, 0.5], chunk_ids=(), rows=(), weights=(), age=None, source=ActionSource.FALLBACK),
     "fallback is not zero motion"),
    (_exec(0.0, [1.0, 1.0, 0.5], weights=(0.5,)), "do not sum to 1"),
])
def test_monitor_flags(record, needle):
    _, mon = _monitor_with(chunk(0, actions=[[1.0, 1.0, 0.5], [1.0, 2.0, 0.5], [1.0, 3.0, 0.5]]))
    found = mon.check(record)
    assert any(needle in v for v in found), found


def test_monitor_flags_rejected_and_purged_chunks():
    stale = chunk(0, obs_time=0.0, max_age=0.05)
    ex, mon = _monitor_with(stale, accepted=False)
    ex.submit(stale, 0.1)  # rejected: stale
    assert any(
        "executed without being accepted" in v for v in mon.check(_exec(0.1, [1.0, 2.0, 0.5], rows=(1,)))
    )
    c = chunk(1, obs_time=0.1)
    mon.register(c)
    ex.submit(c, 0.1)
    tick(ex, 0.1)
    tick(ex, 0.2, authority="operator")  # purged
    found = mon.check(_exec(0.2, [2.0, 2.0, 0.5], chunk_ids=("c1",), rows=(1,), age=0.1))
    assert any("after it was purged" in v for v in found), found


def test_duplicate_delivery_does_not_kill_the_original():
    c = chunk(0)
    ex, mon = _monitor_with(c)
    assert ex.submit(c, 0.0).reason == "duplicate"
    assert mon.check(tick(ex, 0.0)) == []


# ---- the monitor catches broken executors ----------------------------------------------------

HARSH = Schedule(
    profile={
        "control_hz": 20,
        "request_every": 2,
        "latency": {"kind": "spikes", "base": 0.05, "spike": 0.4, "probability": 0.3},
        "jitter": 0.05,
    },
    executor={"aggregation_lambda": 5.0},
    stamp={"checkpoint_id": "ckpt-h", "config_hash": "cfg", "max_age": 0.15},
    chunk_size=20,
    n_ticks=80,
    seed=3,
    takeovers=((30, 40),),
)


def test_harsh_schedule_holds_with_the_real_executor():
    r = run_schedule(HARSH)
    assert r.violations == []
    assert r.metrics.dropped.get("stale", 0) > 0 and r.metrics.purged_chunks > 0


def test_executor_without_freshness_checks_is_caught(monkeypatch):
    monkeypatch.setattr(ChunkExecutor, "_invalid", lambda self, c, age, phase, d2: None)
    r = run_schedule(HARSH)
    assert any("executed at age" in v for v in r.violations)


def test_executor_that_forgets_to_purge_is_caught(monkeypatch):
    real = ChunkExecutor._purge

    def leaky(self, now, new):
        queue = list(self._queue)
        real(self, now, new)
        self._queue = queue  # logs the purge but keeps the chunks

    brief_takeover = Schedule(profile={"control_hz": 20, "request_every": 2}, executor={},
                              stamp={"checkpoint_id": "ckpt-t", "config_hash": "cfg", "max_age": 0.5},
                              chunk_size=10, n_ticks=40, seed=0, takeovers=((20, 22),))
    assert run_schedule(brief_takeover).violations == []
    monkeypatch.setattr(ChunkExecutor, "_purge", leaky)
    r = run_schedule(brief_takeover)
    assert any("after it was purged" in v for v in r.violations)


# ---- the property ------------------------------------------------------------------------------

_prob = st.one_of(st.just(0.0), st.floats(0.0, 0.6))


@st.composite
def latencies(draw, period):
    kind = draw(st.sampled_from(["constant", "lognormal", "spikes", "empirical"]))
    steps = st.floats(0.0, 8.0)
    if kind == "constant":
        return {"kind": kind, "seconds": draw(steps) * period}
    if kind == "lognormal":
        return {
            "kind": kind,
            "median": draw(st.floats(0.1, 4.0)) * period,
            "sigma": draw(st.floats(0.0, 1.5)),
        }
    if kind == "spikes":
        return {
            "kind": kind,
            "base": draw(st.floats(0, 2)) * period,
            "spike": draw(st.floats(0, 20)) * period,
            "probability": draw(st.floats(0, 0.3)),
        }
    return {"kind": kind, "samples": draw(st.lists(steps, min_size=1, max_size=6).map(
        lambda xs: [x * period for x in xs]))}


@st.composite
def schedules(draw):
    hz = draw(st.sampled_from([10.0, 20.0, 50.0, 100.0]))
    period = 1.0 / hz
    n_ticks = draw(st.integers(20, 90))
    k = draw(st.integers(1, 50))
    tick_at = st.integers(1, n_ticks)
    profile = {
        "control_hz": hz,
        "request_every": draw(st.integers(1, 8)),
        "obs_delay_ticks": draw(st.integers(0, 3)),
        "latency": draw(latencies(period)),
        "transport": draw(st.floats(0, 2)) * period,
        "jitter": draw(st.floats(0, 3)) * period,
        "drop_prob": draw(_prob),
        "reorder_prob": draw(_prob),
        "duplicate_prob": draw(_prob),
        "serial": draw(st.booleans()),
    }
    executor_cfg = {
        "max_age": draw(st.none() | st.floats(1, 20).map(lambda x: x * period)),
        "state_threshold": draw(st.none() | st.floats(0.05, 2.0)),
        "aggregate": draw(st.booleans()), "aggregation_lambda": draw(st.floats(0, 50)),
        "deadline": draw(st.none() | st.floats(1, 10).map(lambda x: x * period)),
        "action_bound": draw(st.none() | st.just(1.0)),
        "fallback": draw(st.sampled_from([{}, {"b": "zero_velocity"}])),
    }
    stamp = {
        "checkpoint_id": "ckpt-prop",
        "config_hash": "cfg",
        "max_age": draw(st.floats(0.5, 40)) * period,
        "replacement": draw(st.sampled_from(["replace", "aggregate"])),
        "aggregation_eligible": draw(st.booleans()),
        "n_action_steps": draw(st.none() | st.integers(1, k)),
    }
    phases = draw(st.dictionaries(tick_at, st.sampled_from(["a", "b", "c"]), max_size=3))
    kicks = draw(st.dictionaries(tick_at, st.tuples(st.floats(-1, 1), st.floats(-1, 1)), max_size=2))
    takeovers = draw(
        st.lists(
            st.tuples(st.integers(0, n_ticks), st.integers(1, 15)).map(lambda t: (t[0], t[0] + t[1])),
            max_size=2,
        )
    )
    return Schedule(
        profile=profile,
        executor=executor_cfg,
        stamp=stamp,
        chunk_size=k,
        n_ticks=n_ticks,
        seed=draw(st.integers(0, 2**31 - 1)),
        phases=phases,
        kicks=kicks,
        takeovers=tuple(takeovers),
        nan_every=draw(st.none() | st.integers(2, 5)),
    )


@settings(max_examples=300, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(schedules())
def test_no_executed_action_from_an_expired_or_rejected_chunk(schedule):
    r = run_schedule(schedule)
    assert r.violations == [], (schedule.to_dict(), r.violations[:3])
    m = r.metrics
    assert m.ticks == len(r.trail) == m.chunk_ticks + m.aggregate_ticks + m.underrun_ticks + m.withheld_ticks
    # ages meet max_age with clock.TIME_EPS of slack (docs/INTERFACES.md): float error never decides
    assert (
        m.action_age.max is None or m.action_age.max <= max(c.max_age for c in r.chunks.values()) + TIME_EPS
    )
