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
    return simulate(toy_policy(k), ToyPlant(**kw.pop("plant", {})), prof, cfg or config(), stamp, n, seed, **kw)


def test_zero_latency_runs_row_zero_on_the_request_tick():
    r = run(profile(), n=6)
    assert [t.rows for t in r.trail[:4]] == [(0,), (1,), (2, 0), (3, 1)]
    assert [t.chunk_ids for t in r.trail[:3]] == [("ckpt-toy#0",), ("ckpt-toy#0",), ("ckpt-toy#0", "ckpt-toy#1")]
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
