"""ChunkPipeline / simulate: arrival times, transport faults, takeovers, determinism for a seed."""

from __future__ import annotations

import numpy as np
import pytest

from ilgate.errors import ConfigError
from ilgate.runtime import ActionSource, ChunkPipeline, ChunkStamp, FaultProfile, RejectReason, simulate
from ilgate.runtime.testing import ToyPlant, toy_policy

from .factories import config

HZ = 10  # matches factories.DT = 0.1 s
STAMP = ChunkStamp(checkpoint_id="ckpt-toy", config_hash="cfg", max_age=0.6, calibration_epoch="e0")


def profile(**kw) -> FaultProfile:
    base = dict(control_hz=HZ, request_every=2)
    base.update(kw)
    return FaultProfile.from_dict(base)


def run(prof, n=40, seed=0, k=6, cfg=None, stamp=STAMP, **kw):
    return simulate(
        toy_policy(k), ToyPlant(**kw.pop("plant", {})), prof, cfg or config(), stamp, n, seed, **kw
    )


def test_zero_latency_runs_row_zero_on_the_request_tick():
    r = run(profile(), n=6)
    assert [t.rows for t in r.trail[:4]] == [(0,), (1,), (2, 0), (3, 1)]
    assert [t.chunk_ids for t in r.trail[:3]] == [
        ("ckpt-toy#0",),
        ("ckpt-toy#0",),
        ("ckpt-toy#0", "ckpt-toy#1"),
    ]
    assert r.trail[0].age == 0.0 and r.trail[2].age == pytest.approx(0.2)
    assert not r.violations and r.metrics.underrun_ticks == 0


def test_constant_latency_delays_the_first_chunk():
    r = run(profile(latency={"kind": "constant", "seconds": 0.2}), n=8)
    assert [t.source for t in r.trail[:2]] == [ActionSource.FALLBACK] * 2
    first = r.trail[2]
    assert first.chunk_ids[0] == "ckpt-toy#0" and first.rows[0] == 2 and first.age == pytest.approx(0.2)
    assert r.pipeline.decision_age.p50 == pytest.approx(0.2)
    assert not r.violations


def test_drop_everything_means_fallback_only():
    r = run(profile(drop_prob=1.0), n=20)
    assert all(t.source is ActionSource.FALLBACK for t in r.trail)
    assert r.pipeline.dropped == r.pipeline.requests == 10 and r.metrics.submitted == 0
    assert r.metrics.fallback_activations == 1 and r.metrics.underrun_ticks == 20


def test_every_duplicate_is_rejected_as_duplicate():
    r = run(profile(duplicate_prob=1.0, jitter=0.15), n=40)
    assert r.pipeline.duplicated > 0
    submitted_ids = [e.chunk_id for e in r.events if e.kind in ("accepted", "rejected")]
    second_deliveries = len(submitted_ids) - len(set(submitted_ids))
    assert second_deliveries > 0
    assert r.metrics.rejected.get(RejectReason.DUPLICATE, 0) == second_deliveries
    assert not r.violations


def test_reordered_chunks_are_rejected_or_still_fresh():
    r = run(profile(reorder_prob=0.5), n=60)
    assert r.pipeline.reordered > 0 and r.metrics.rejected.get("reordered", 0) > 0
    assert not r.violations


def test_observation_delay_sets_obs_time():
    seen = []

    def policy(history):
        seen.append(len(history))
        return np.zeros((4, 3))

    r = simulate(policy, ToyPlant(), profile(obs_delay_ticks=3), config(), STAMP, 10, 0)
    chunks = list(r.chunks.values())
    assert [c.obs_time for c in chunks] == pytest.approx([0.0, 0.0, 0.1, 0.3, 0.5])
    assert seen == [1, 1, 2, 4, 6]  # the history ends at the conditioning frame


def test_serial_server_skips_requests_while_busy():
    r = run(profile(serial=True, latency={"kind": "constant", "seconds": 0.3}), n=20)
    assert r.pipeline.skipped_busy > 0 and r.pipeline.requests + r.pipeline.skipped_busy == 10


def test_n_action_steps_truncates_the_chunk():
    r = run(profile(), n=4, stamp=STAMP.model_copy(update={"n_action_steps": 2}))
    assert {c.chunk_size for c in r.chunks.values()} == {2}


def test_takeover_purges_and_in_flight_chunks_are_refused():
    auth = lambda n: "operator" if 10 <= n < 15 else "autonomous"  # noqa: E731
    r = run(profile(latency={"kind": "constant", "seconds": 0.15}), n=30, authority_fn=auth)
    m = r.metrics
    assert m.purges == 2 and m.withheld_ticks == 5
    assert m.rejected.get("not_autonomous", 0) + m.rejected.get("authority_changed", 0) > 0
    assert all(t.source is ActionSource.WITHHELD for t in r.trail[10:15])
    assert not r.violations


def test_phase_change_and_kick_invalidate_chunks():
    r = run(profile(latency={"kind": "constant", "seconds": 0.1}), n=30, cfg=config(state_threshold=0.3),
            plant={"phases": {0: "a", 12: "b"}, "kicks": {20: (1.0, 0.0)}})
    reasons = {**r.metrics.rejected, **r.metrics.dropped}
    assert "phase_changed" in reasons and "state_diverged" in reasons
    assert not r.violations


def test_a_chunk_conditioned_on_the_phase_change_tick_runs_on_that_tick():
    # A request every tick, no latency: the chunk observed on tick 4, in the new phase "b", arrives
    # on tick 4 and must run there, not be refused for a phase the executor had not yet seen.
    r = run(profile(request_every=1), n=8, plant={"phases": {0: "a", 4: "b"}})
    assert r.trail[4].source is ActionSource.CHUNK and r.trail[4].chunk_ids == ("ckpt-toy#4",)
    assert "phase_changed" not in r.metrics.rejected and r.metrics.underrun_ticks == 0
    assert not r.violations


def test_a_chunk_conditioned_before_the_phase_change_is_still_refused():
    # One tick of latency: chunk #3 (observed on tick 3, phase "a") arrives on tick 4, in "b".
    r = run(profile(request_every=1, latency={"kind": "constant", "seconds": 0.1}), n=8,
            plant={"phases": {0: "a", 4: "b"}})
    refused = [e for e in r.events if e.kind == "rejected"]
    assert [(e.chunk_id, e.reason) for e in refused] == [("ckpt-toy#3", RejectReason.PHASE_CHANGED)]
    assert r.trail[5].chunk_ids == ("ckpt-toy#4",) and not r.violations


def test_limits_of_whole_ticks_are_not_decided_by_float_error():
    # Two ticks of latency against a two-tick deadline; rows run at ages 2 and 3 ticks against a
    # three-tick max age. Every age sits exactly on its limit, and none of it may count as late.
    r = run(
        profile(latency={"kind": "constant", "seconds": 0.2}),
        n=60,
        cfg=config(deadline=0.2, max_age=0.3),
        stamp=STAMP.model_copy(update={"max_age": 0.3}),
    )
    assert r.metrics.deadline_misses == 0 and r.metrics.rejected == {}
    assert r.metrics.underrun_ticks == 2  # only the two ticks before the first chunk arrives
    assert r.metrics.action_age.max == pytest.approx(0.3) and not r.violations


def test_same_seed_same_run_other_seed_other_run():
    prof = profile(latency={"kind": "lognormal", "median": 0.1, "sigma": 1.0}, jitter=0.1, drop_prob=0.2,
                   reorder_prob=0.2, duplicate_prob=0.2)
    a, b, c = run(prof, seed=5), run(prof, seed=5), run(prof, seed=6)
    record = lambda r: ([t.to_record() for t in r.trail], [e.to_record() for e in r.events])  # noqa: E731
    assert record(a) == record(b)
    assert a.metrics == b.metrics and a.pipeline == b.pipeline
    assert record(a) != record(c)


def test_profile_and_executor_must_agree():
    with pytest.raises(ConfigError, match="clock"):
        ChunkPipeline(toy_policy(4), profile(clock_domain="other"), config(), STAMP, 0)
    with pytest.raises(ConfigError, match="control_period"):
        ChunkPipeline(toy_policy(4), profile(control_hz=50), config(), STAMP, 0)
    with pytest.raises(ConfigError, match=r"\(K, A\)"):
        simulate(lambda h: np.zeros(3), ToyPlant(), profile(), config(), STAMP, 2, 0)
