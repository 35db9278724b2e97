"""ChunkExecutor: every rejection reason, fallback, purge, aggregation weights, clock discipline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ilgate.errors import ConfigError, IlgateError
from ilgate.runtime import ActionSource, EventKind, ExecutorConfig, FallbackKind, RejectReason

from .factories import DT, chunk, executor, tick

# ---- every rejection reason at submission -----------------------------------------------------


def _stale():
    ex = executor()
    return ex.submit(chunk(0, obs_time=0.0, max_age=0.25), now=0.3)


def _stale_by_controller_cap():
    ex = executor(max_age=0.15)  # the chunk claims 1 s; the controller allows 0.15 s
    return ex.submit(chunk(0, obs_time=0.0, max_age=1.0), now=0.2)


def _reordered():
    ex = executor()
    assert ex.submit(chunk(2, obs_time=0.0), 0.0).accepted
    return ex.submit(chunk(1, obs_time=0.0), 0.0)


def _duplicate():
    ex = executor()
    c = chunk(0)
    assert ex.submit(c, 0.0).accepted
    return ex.submit(c, 0.0)


def _phase_changed():
    ex = executor()
    tick(ex, 0.0, phase="b")
    return ex.submit(chunk(0, obs_time=0.0, phase="a"), 0.0)


def _state_diverged():
    ex = executor(state_threshold=0.5)
    tick(ex, 0.0, state=(1.0, 0.0))
    return ex.submit(chunk(0, obs_time=0.0, state=(0.0, 0.0)), 0.0)


def _not_autonomous():
    ex = executor()
    tick(ex, 0.0, authority="operator")
    return ex.submit(chunk(0, obs_time=0.0), 0.0)


def _authority_changed():
    ex = executor()
    tick(ex, 0.0)
    tick(ex, 0.1, authority="operator")  # takeover
    tick(ex, 0.2)  # handback
    return ex.submit(chunk(0, obs_time=0.1), 0.2)  # conditioned before the handback


def _controller_mode():
    ex = executor()
    return ex.submit(chunk(0, controller_mode="joint_velocity"), 0.0)


def _calibration_epoch():
    ex = executor(calibration_epoch="e1")
    return ex.submit(chunk(0), 0.0)  # conditioned under e0


def _config_mismatch():
    ex = executor(config_hash="other")
    return ex.submit(chunk(0), 0.0)


def _action_bounds():
    ex = executor(action_bound=1.0)
    return ex.submit(chunk(0, actions=[[0.0, 2.0, 0.0]]), 0.0)


def _exhausted():
    ex = executor()
    return ex.submit(chunk(0, obs_time=0.0, k=2), now=0.25)  # rows at 0.0, 0.1: both slots past


SUBMIT_CASES = {
    RejectReason.STALE: _stale,
    RejectReason.REORDERED: _reordered,
    RejectReason.DUPLICATE: _duplicate,
    RejectReason.PHASE_CHANGED: _phase_changed,
    RejectReason.STATE_DIVERGED: _state_diverged,
    RejectReason.NOT_AUTONOMOUS: _not_autonomous,
    RejectReason.AUTHORITY_CHANGED: _authority_changed,
    RejectReason.CONTROLLER_MODE: _controller_mode,
    RejectReason.CALIBRATION_EPOCH: _calibration_epoch,
    RejectReason.CONFIG_MISMATCH: _config_mismatch,
    RejectReason.ACTION_BOUNDS: _action_bounds,
    RejectReason.EXHAUSTED: _exhausted,
}


def test_every_reason_has_a_case():
    assert set(SUBMIT_CASES) == set(RejectReason)


@pytest.mark.parametrize("reason", list(SUBMIT_CASES), ids=str)
def test_submit_rejects_with_reason(reason):
    sub = SUBMIT_CASES[reason]()
    assert not sub.accepted
    assert sub.reason is reason
    assert sub.detail


def test_controller_cap_on_max_age():
    sub = _stale_by_controller_cap()
    assert sub.reason is RejectReason.STALE and "0.15" in sub.detail


def test_rejection_is_logged_and_counted():
    ex = executor()
    ex.submit(chunk(0, obs_time=0.0, max_age=0.25), now=0.3)
    ev = ex.events[-1]
    assert (ev.kind, ev.chunk_id, ev.reason) == (EventKind.REJECTED, "c0", RejectReason.STALE)
    m = ex.metrics()
    assert m.rejected == {"stale": 1} and m.accepted == 0 and m.stale_rejections == 1


def test_non_finite_action_rejected():
    ex = executor()
    sub = ex.submit(chunk(0, actions=[[0.0, math.nan, 0.0]]), 0.0)
    assert sub.reason is RejectReason.ACTION_BOUNDS and "non-finite" in sub.detail


def test_duplicate_of_a_rejected_chunk_is_a_duplicate():
    ex = executor()
    c = chunk(0, obs_time=0.0, max_age=0.05)
    assert ex.submit(c, 0.1).reason is RejectReason.STALE
    assert ex.submit(c, 0.1).reason is RejectReason.DUPLICATE


def test_phase_round_trip_rejects_chunk_from_before_the_change():
    ex = executor()
    tick(ex, 0.0, phase="a")
    tick(ex, 0.1, phase="b")
    tick(ex, 0.2, phase="a")  # back in "a", but the chunk below saw the world before "b"
    sub = ex.submit(chunk(0, obs_time=0.0, phase="a"), 0.2)
    assert sub.reason is RejectReason.PHASE_CHANGED


def test_observe_admits_a_chunk_of_the_phase_entered_this_tick():
    ex = executor()
    tick(ex, 0.0, phase="a")
    ex.observe(0.1, np.zeros(2), "b", "autonomous")  # the tick's phase, before its arrivals
    assert ex.submit(chunk(1, obs_time=0.1, phase="b"), 0.1).accepted
    late = ex.submit(chunk(2, obs_time=0.0, phase="b"), 0.1)  # conditioned before the change
    assert late.reason is RejectReason.PHASE_CHANGED
    out = tick(ex, 0.1, phase="b")
    assert out.source is ActionSource.CHUNK and out.chunk_ids == ("c1",) and ex.metrics().ticks == 2


def test_observe_purges_on_takeover_before_arrivals():
    ex = executor()
    assert ex.submit(chunk(0), 0.0).accepted
    tick(ex, 0.0)
    ex.observe(0.1, np.zeros(2), "a", "operator")
    assert not ex.queue and ex.metrics().purges == 1
    assert ex.submit(chunk(1, obs_time=0.1), 0.1).reason is RejectReason.NOT_AUTONOMOUS
    assert tick(ex, 0.1, authority="operator").source is ActionSource.WITHHELD
    assert ex.metrics().purges == 1  # observing the same authority again purges nothing


@pytest.mark.parametrize("lag", [1, 2, 3, 4, 5])
def test_age_exactly_at_the_limit_is_in_time(lag):
    # Times built from tick counts, as the pipeline builds them: (i + lag) * DT - i * DT lands
    # above lag * DT about half the time. None of that float error may count as late.
    ex = executor(max_age=lag * DT, deadline=lag * DT)
    for i in range(40):
        c = chunk(i, obs_time=i * DT, k=lag + 1, max_age=lag * DT)
        assert ex.submit(c, (i + lag) * DT).accepted, (i, lag)
        out = tick(ex, (i + lag) * DT)
        assert out.chunk_ids == (f"c{i}",) and out.rows == (lag,), (i, lag)
    assert ex.metrics().deadline_misses == 0 and ex.metrics().stale_rejections == 0


def test_one_tick_past_the_limit_is_still_late():
    ex = executor(max_age=2 * DT, deadline=2 * DT)
    assert ex.submit(chunk(0, obs_time=0.0, k=4, max_age=2 * DT), 3 * DT).reason is RejectReason.STALE
    assert ex.metrics().deadline_misses == 1


# ---- the same checks again at execution time ----------------------------------------------------


def test_rows_run_at_their_intended_times_with_provenance():
    ex = executor()
    assert ex.submit(chunk(0, obs_time=0.0), 0.0).accepted
    for j in range(4):
        out = tick(ex, j * DT)
        assert out.source is ActionSource.CHUNK
        assert out.chunk_ids == ("c0",) and out.sequences == (0,) and out.rows == (j,)
        assert out.action.tolist() == [1.0, j + 1.0, 0.5]
        assert out.age == pytest.approx(j * DT)
    assert tick(ex, 4 * DT).source is ActionSource.FALLBACK
    assert any(e.kind is EventKind.EXHAUSTED for e in ex.events)


def test_late_chunk_skips_its_past_rows():
    ex = executor()
    ex.submit(chunk(0, obs_time=0.0), now=0.2)  # arrived two periods after its observation
    out = tick(ex, 0.2)
    assert out.rows == (2,) and out.age == pytest.approx(0.2)


def test_expired_actions_are_never_executed():
    ex = executor()
    ex.submit(chunk(0, obs_time=0.0, k=10, max_age=0.25), 0.0)
    outs = [tick(ex, j * DT) for j in range(6)]
    assert [o.source for o in outs[:3]] == [ActionSource.CHUNK] * 3
    assert all(o.source is ActionSource.FALLBACK for o in outs[3:])  # age 0.3 > 0.25
    dropped = [e for e in ex.events if e.kind is EventKind.DROPPED]
    assert [(e.chunk_id, e.reason, e.time) for e in dropped] == [
        ("c0", RejectReason.STALE, pytest.approx(0.3))
    ]
    assert ex.metrics().action_age.max <= 0.25


def test_phase_change_drops_queued_chunk():
    ex = executor()
    ex.submit(chunk(0), 0.0)
    tick(ex, 0.0)
    out = tick(ex, 0.1, phase="b")
    assert out.source is ActionSource.FALLBACK
    assert ex.events[-3].reason is RejectReason.PHASE_CHANGED and not ex.queue


def test_state_divergence_drops_queued_chunk_with_scale():
    ex = executor(state_threshold=1.0, state_scale=(0.1, 1.0))  # dim 0 counts ten times as much
    ex.submit(chunk(0, state=(0.0, 0.0)), 0.0)
    assert tick(ex, 0.0, state=(0.0, 0.9)).source is ActionSource.CHUNK  # 0.9 < 1
    out = tick(ex, 0.1, state=(0.2, 0.0))  # scaled distance 2 > 1
    assert out.source is ActionSource.FALLBACK
    assert ex.metrics().dropped == {"state_diverged": 1}


def test_nan_state_counts_as_diverged():
    ex = executor(state_threshold=1.0)
    ex.submit(chunk(0), 0.0)
    assert tick(ex, 0.0, state=(math.nan, 0.0)).source is ActionSource.FALLBACK


# ---- fallback ----------------------------------------------------------------------------------


def test_underrun_runs_the_fallback_not_the_last_action():
    ex = executor()
    ex.submit(chunk(0, k=2, actions=[[0.4, -0.3, 0.7], [0.4, -0.3, 0.8]]), 0.0)
    last = [tick(ex, 0.0), tick(ex, 0.1)][-1]
    outs = [tick(ex, t) for t in (0.2, 0.3, 0.4, 0.5)]
    for out in outs:
        assert out.source is ActionSource.FALLBACK and out.is_fallback
        assert out.action.tolist() == [0.0, 0.0, 0.8]  # zero motion, gripper held at its last command
        assert not np.array_equal(out.action, last.action)
        assert out.chunk_ids == () and out.age is None and out.fallback == "hold"
    m = ex.metrics()
    assert (m.underrun_ticks, m.fallback_activations) == (4, 1)
    kinds = [e.kind for e in ex.events]
    assert kinds.count(EventKind.UNDERRUN) == 1 and kinds.count(EventKind.FALLBACK) == 1


def test_fallback_before_any_command_holds_the_initial_gripper():
    out = tick(executor(initial_gripper=-1.0), 0.0)
    assert out.action.tolist() == [0.0, 0.0, -1.0]


def test_fallback_kind_per_phase():
    ex = executor(fallback={"grasp": "zero_velocity"})
    assert tick(ex, 0.0, phase="grasp").fallback == "zero_velocity"  # controller's table
    assert tick(ex, 0.1, phase="lift").fallback == "hold"  # default
    ex2 = executor()
    ex2.submit(chunk(0, phase="lift", k=1, fallback={"lift": FallbackKind.ZERO_VELOCITY}), 0.0)
    tick(ex2, 0.0, phase="lift")
    assert tick(ex2, 0.1, phase="lift").fallback == "zero_velocity"  # the chunk's declaration


def test_second_underrun_is_a_second_activation():
    ex = executor()
    ex.submit(chunk(0, k=1), 0.0)
    tick(ex, 0.0), tick(ex, 0.1)
    ex.submit(chunk(1, obs_time=0.2, k=1), 0.2)
    tick(ex, 0.2), tick(ex, 0.3)
    assert ex.metrics().fallback_activations == 2


# ---- authority -----------------------------------------------------------------------------------


def test_takeover_and_handback_purge_the_queue():
    ex = executor()
    ex.submit(chunk(0, k=10), 0.0)
    tick(ex, 0.0)
    out = tick(ex, 0.1, authority="operator")
    assert out.source is ActionSource.WITHHELD and out.action.tolist() == [0.0, 0.0, 0.5]
    assert not ex.queue
    assert [e.kind for e in ex.events[-2:]] == [EventKind.PURGE, EventKind.PURGED]
    ex.submit(chunk(1, obs_time=0.1), 0.1)  # refused during the takeover
    assert tick(ex, 0.2).source is ActionSource.FALLBACK  # handback with an empty queue
    m = ex.metrics()
    assert (m.purges, m.purged_chunks, m.withheld_ticks) == (2, 1, 1)
    assert m.rejected == {"not_autonomous": 1}
    assert ex.submit(chunk(2, obs_time=0.2), 0.2).accepted  # conditioned after handback


def test_stop_authority_is_not_autonomous():
    ex = executor()
    ex.submit(chunk(0), 0.0)
    assert tick(ex, 0.0, authority="stopped").source is ActionSource.WITHHELD


# ---- aggregation and replacement ---------------------------------------------------------------


def test_aggregation_weights_exact():
    lam = 10.0  # 1/s
    ex = executor(aggregation_lambda=lam)
    ex.submit(chunk(0, obs_time=0.0), 0.1)
    ex.submit(chunk(1, obs_time=0.1), 0.1)
    tick(ex, 0.1)
    out = tick(ex, 0.2)  # ages 0.2 (row 2 of c0) and 0.1 (row 1 of c1)
    w_old = math.exp(-lam * 0.2) / (math.exp(-lam * 0.2) + math.exp(-lam * 0.1))
    assert w_old == pytest.approx(1 / (1 + math.e), rel=1e-12)
    assert out.source is ActionSource.AGGREGATE
    assert out.chunk_ids == ("c0", "c1") and out.rows == (2, 1)
    assert out.weights == pytest.approx((w_old, 1 - w_old), rel=1e-12)
    expected = w_old * np.array([1.0, 3.0, 0.5]) + (1 - w_old) * np.array([2.0, 2.0, 0.5])
    np.testing.assert_allclose(out.action, expected, rtol=1e-12)
    assert out.age == pytest.approx(0.2)  # the oldest contributor's


def test_lambda_zero_is_the_plain_mean():
    ex = executor(aggregation_lambda=0.0)
    for s in range(3):
        ex.submit(chunk(s, obs_time=s * DT), s * DT)
    out = tick(ex, 0.2)
    assert out.weights == pytest.approx((1 / 3,) * 3)
    np.testing.assert_allclose(out.action, [2.0, 2.0, 0.5])  # mean of (1,3), (2,2), (3,1)


def test_aggregation_excludes_invalid_chunks():
    ex = executor()
    ex.submit(chunk(0, obs_time=0.0, max_age=0.15), 0.1)
    ex.submit(chunk(1, obs_time=0.1), 0.1)
    assert tick(ex, 0.1).source is ActionSource.AGGREGATE
    out = tick(ex, 0.2)  # c0 is 0.2 s old > 0.15: it must not take part
    assert out.chunk_ids == ("c1",) and out.source is ActionSource.CHUNK


def test_ineligible_chunk_runs_alone():
    ex = executor()
    ex.submit(chunk(0, obs_time=0.0), 0.1)
    ex.submit(chunk(1, obs_time=0.1, aggregation_eligible=False), 0.1)
    out = tick(ex, 0.1)
    assert out.chunk_ids == ("c1",) and [c.chunk_id for c in ex.queue] == ["c1"]


def test_aggregation_off_newest_valid_replaces_the_queue():
    ex = executor(aggregate=False)
    ex.submit(chunk(0, obs_time=0.0), 0.1)
    ex.submit(chunk(1, obs_time=0.1), 0.1)
    out = tick(ex, 0.1)
    assert out.chunk_ids == ("c1",)
    assert ex.metrics().replaced == 1 and [c.chunk_id for c in ex.queue] == ["c1"]


def test_replace_rule_takes_over_once_it_covers_the_tick():
    ex = executor()
    ex.submit(chunk(0, obs_time=0.0), 0.0)
    future = chunk(1, obs_time=0.0, replacement="replace", action_times=0.2 + DT * np.arange(4))
    ex.submit(future, 0.0)
    assert tick(ex, 0.0).chunk_ids == ("c0",)  # the replacement has no row for t=0 yet
    tick(ex, 0.1)
    out = tick(ex, 0.2)
    assert out.chunk_ids == ("c1",) and out.rows == (0,)
    assert [e.kind for e in ex.events if e.chunk_id == "c0"][-1] is EventKind.REPLACED


# ---- clocks and config ----------------------------------------------------------------------------


def test_mixing_clock_domains_is_refused():
    ex = executor()
    with pytest.raises(IlgateError, match="clock"):
        ex.submit(chunk(0, clock_domain="monotonic@robot"), 0.0)


def test_time_must_not_go_backwards():
    ex = executor()
    tick(ex, 0.2)
    with pytest.raises(IlgateError, match="monotonic"):
        tick(ex, 0.1)


def test_shape_mismatches_are_config_errors():
    ex = executor()
    with pytest.raises(ConfigError, match="action dim"):
        ex.submit(chunk(0, actions=np.zeros((2, 4))), 0.0)
    tick(ex, 0.0, state=(0.0, 0.0))
    with pytest.raises(ConfigError, match="3 dims, expected 2"):
        tick(ex, 0.1, state=(0.0, 0.0, 0.0))


def test_deadline_misses_are_counted():
    ex = executor(deadline=0.15)
    ex.submit(chunk(0, obs_time=0.0), 0.1)
    ex.submit(chunk(1, obs_time=0.0), 0.2)  # 0.2 s after its observation
    m = ex.metrics()
    assert m.deadline_misses == 1 and m.accepted == 2


def test_an_absolute_mode_without_its_start_command_cannot_run():
    """The config may leave the start command to each episode; the executor refuses to run without one
    (holding zero would command every joint to 0)."""
    with pytest.raises(ConfigError, match="absolute: the executor needs initial_command"):
        executor(controller_mode="joint_position")


def test_an_action_range_refuses_a_chunk_leaving_it():
    ex = executor(action_range=[[-1.0, -1.0, 0.0], [1.0, 1.0, 1.0]])
    inside = chunk(0, k=2, actions=[[0.5, -0.5, 1.0], [0.9, 0.0, 0.0]])
    outside = chunk(1, k=2, actions=[[0.5, -0.5, 1.0], [0.9, 0.0, 1.5]])
    assert ex.submit(inside, 0.0).accepted
    refused = ex.submit(outside, 0.0)
    assert not refused.accepted and refused.reason == "action_bounds"
    assert "action[1, 2] = 1.5 outside [0, 1]" in refused.detail


@pytest.mark.parametrize("bad, needle", [
    ({"control_period": 0}, "control_period"),
    ({"gripper_index": 9}, "grippers must be distinct indices of an action of dim 3, got [9]"),
    ({"grippers": [0, 0]}, "grippers must be distinct indices of an action of dim 3, got [0, 0]"),
    ({"action_range": [[0.0, 0.0, 0.0], [1.0, -1.0, 1.0]]}, "action_range must be two lists of 3 finite"),
    ({"controller_mode": "joint_position", "initial_command": [0.0, float("nan"), 1.0]},
     "initial_command must be 3 finite numbers"),
    ({"state_threshold": 1.0, "state_scale": [1.0, -2.0]}, "-2.0"),
    ({"fallback": {"grasp": "retreat"}}, "retreat"),
    ({"unknown_field": 1}, "unknown_field"),
])
def test_config_errors_name_the_bad_value(bad, needle):
    data = dict(clock_domain="sim", control_period=DT, action_dim=3, grippers=[2])
    if "gripper_index" in bad:  # the one-gripper spelling replaces the list
        data.pop("grippers")
    data.update(bad)
    with pytest.raises(ConfigError, match="bad executor config") as e:
        ExecutorConfig.from_dict(data)
    assert needle in str(e.value)


def test_unknown_authority_is_refused():
    with pytest.raises(IlgateError, match="unknown authority 'pilot'"):
        tick(executor(), 0.0, authority="pilot")
