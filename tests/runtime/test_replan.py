"""The nominal (fault-free) path must never run dry and must not reject a chunk for the robot
having moved the way the chunk said: the state allowance grows with the chunk's age, and a
rejection or a phase change requests a new chunk at once."""

from __future__ import annotations

import numpy as np

from ilgate.runtime import ActionSource, FaultProfile, RejectReason, simulate
from ilgate.runtime.testing import ToyPlant, toy_policy

from .factories import DT, chunk, config, executor, tick

HZ = 10


def _profile(**kw) -> FaultProfile:
    return FaultProfile.from_dict({"control_hz": HZ, "request_every": 4, **kw})


def _stamp():
    from ilgate.runtime import ChunkStamp
    return ChunkStamp(checkpoint_id="ckpt-toy", config_hash="cfg", max_age=1.0, calibration_epoch="e0")


def test_state_allowance_grows_with_age():
    # A chunk conditioned at the origin; 3 periods later the robot is 0.25 away.
    fixed = executor(state_threshold=0.1)
    fixed.submit(chunk(0, 0.0, k=6), 0.0)
    tick(fixed, 0.0)
    out = tick(fixed, 3 * DT, state=(0.25, 0.0))
    assert out.source is ActionSource.FALLBACK and fixed.metrics().dropped == {"state_diverged": 1}

    moving = executor(state_threshold=0.1, state_step=0.06)  # 0.1 + 3 * 0.06 = 0.28 >= 0.25
    moving.submit(chunk(0, 0.0, k=6), 0.0)
    tick(moving, 0.0)
    assert tick(moving, 3 * DT, state=(0.25, 0.0)).source is ActionSource.CHUNK
    # ... but a jump well beyond one step per period is still divergence
    assert tick(moving, 4 * DT, state=(0.9, 0.0)).source is ActionSource.FALLBACK
    assert moving.metrics().dropped == {"state_diverged": 1}


def test_covers_has_no_side_effects():
    ex = executor(state_threshold=0.1)
    ex.submit(chunk(0, 0.0, k=2), 0.0)
    ex.observe(0.0, np.zeros(2), "a", "autonomous")
    assert ex.covers(0.0) and ex.covers(DT) and not ex.covers(2 * DT)
    ex.observe(DT, np.array([5.0, 0.0]), "a", "autonomous")
    assert not ex.covers(DT)
    assert ex.metrics().dropped == {} and len(ex.queue) == 1


def test_zero_latency_with_replan_never_underruns_across_phase_changes_and_kicks():
    plant = dict(phases={0: "a", 5: "b", 11: "c"}, kicks={7: (0.5, 0.0), 15: (-0.4, 0.2)})
    cfg = config(state_threshold=0.2)
    without = simulate(toy_policy(6), ToyPlant(**plant), _profile(), cfg, _stamp(), 30, 0)
    assert without.metrics.underrun_ticks > 0  # the old schedule waits for the next request tick
    with_replan = simulate(toy_policy(6), ToyPlant(**plant), _profile(), cfg, _stamp(), 30, 0, replan=True)
    m = with_replan.metrics
    assert m.underrun_ticks == 0 and not with_replan.violations
    assert (m.dropped.get(RejectReason.PHASE_CHANGED, 0) + m.dropped.get(RejectReason.STATE_DIVERGED, 0)) >= 2


def test_replan_waits_for_a_chunk_in_flight():
    # With latency, a replan is not re-requested every tick while a chunk is on its way.
    prof = _profile(latency={"kind": "constant", "seconds": 0.3})
    r = simulate(toy_policy(6), ToyPlant(), prof, config(), _stamp(), 12, 0, replan=True)
    assert r.pipeline.requests <= 12 // 4 + 2
    assert not r.violations
