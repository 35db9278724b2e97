"""sequence_replay on a tiny real checkpoint and on the release's stored test windows."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ilgate.gates import GATES
from ilgate.release.frames import read_frames
from ilgate.sim.tasks import POS_SCALE
from ilgate.verdicts import GateStatus

from .timing_world import context, world

pytestmark = pytest.mark.sim
GATE = GATES["sequence_replay"]


class RampPolicy:
    """Every chunk's rows are one constant action whose dx is the observation's tick count:
    within a chunk the action does not change, across a boundary it jumps by H_e x 0.01."""

    def __init__(self, manifest):
        self.manifest = manifest

    def reset(self):
        pass

    def predict_chunk(self, history):
        row = np.zeros(7)
        row[0] = 0.01 * len(history)
        return np.tile(row, (self.manifest.chunk_size, 1))  # (K, 7)


def _ramp(k: int, h_e: int) -> RampPolicy:
    base = world().chunked.manifest
    return RampPolicy(
        SimpleNamespace(
            checkpoint_id="ckpt-ramp",
            processor_id=base.processor_id,
            stage="chunked",
            n_obs_steps=1,
            chunk_size=k,
            n_action_steps=h_e,
            aggregation="none",
            aggregation_weight=None,
        )
    )


def test_replays_test_windows_through_the_executor():
    ctx = context("sequence_replay", "windows = 1")
    r = GATE.run(ctx)
    m = r.metrics
    assert r.status == GateStatus.PASS and r.owner == "horizon/aggregation config"
    assert m["windows"] == 1 and m["invariant_violations"] == 0
    for key in ("jerk.boundary", "jerk.within", "jerk.ratio", "jerk.expert", "jerk.boundary_vs_expert",
                "overlap_disagreement", "action_age_p50_s", "action_age_p95_s", "action_age_max_s",
                "endpoint_error_m", "endpoint_error_p95_m", "tracking_l1"):
        assert m[key] is not None and np.isfinite(m[key]), key
    c = r.details["contract"]
    assert (c["chunk_size"], c["request_every"], c["max_age_steps"]) == (4, 2, 3)  # K, H_e, K - 1
    assert m["action_age_max_s"] <= c["max_age_steps"] / c["control_hz"] + 1e-9
    assert [a.name for a in r.artifacts] == ["replay"] and (ctx.report_dir / r.artifacts[0].path).is_file()
    again = GATE.run(context("sequence_replay", "windows = 1"))
    assert again.metrics == m  # deterministic: no wall clock in the metrics


def test_plain_bc_has_no_within_chunk_or_overlap_metrics():
    m = GATE.run(context("sequence_replay", "windows = 1", candidate=world().bc)).metrics
    assert m["jerk.within"] is None and m["jerk.ratio"] is None and m["overlap_disagreement"] is None
    assert (
        m["jerk.boundary"] is not None and m["jerk.boundary_vs_expert"] is not None
    )  # every tick is a boundary
    assert m["action_age_max_s"] == 0.0


def test_temporal_ensembling_blends_overlapping_chunks():
    r = GATE.run(context("sequence_replay", "windows = 1", candidate=world().ensembled))
    c = r.details["contract"]
    assert c["aggregate"] and c["request_every"] == 1
    assert c["aggregation_lambda"] == pytest.approx(0.01 * 20)  # ACT's per-step coefficient x fps, per second
    assert (
        r.metrics["invariant_violations"] == 0 and r.metrics["action_age_max_s"] >= 0.05
    )  # older rows blended


def test_boundary_jump_is_separated_from_within_chunk_change():
    # No state check: the ramp policy is about chunk boundaries only.
    m = GATE.run(
        context("sequence_replay", "windows = 1\nstate_threshold = 10.0", candidate=_ramp(4, 2))
    ).metrics
    assert m["jerk.within"] == pytest.approx(0.0, abs=1e-12)
    # H_e ticks x 0.01 at a scheduled request; a phase change in the recorded episode replans at
    # once, 1 tick after the last chunk at least, instead of leaving fallback ticks.
    assert 0.01 - 1e-9 <= m["jerk.boundary"] <= 0.02 + 1e-9 and m["underrun_rate"] == 0
    assert m["overlap_disagreement"] == pytest.approx(0.01, rel=1e-6)  # chunks one tick apart


def test_latency_ages_the_executed_actions():
    m = GATE.run(context("sequence_replay", "windows = 1\nlatency_steps = 1")).metrics
    assert m["action_age_p50_s"] >= 0.05 - 1e-9  # nothing runs younger than the latency


def test_threshold_failure_names_the_owner():
    r = GATE.run(context("sequence_replay", "windows = 1",
                         '[[gate.threshold]]\nmetric = "jerk.boundary"\nupper = 0.0'))
    assert r.status == GateStatus.FAIL and "jerk.boundary" in r.reason
    assert r.owner == "horizon/aggregation config"


class ZeroPolicy(RampPolicy):
    """Never moves: whatever its K and H_e, the executor sends zero motion on every tick."""

    def predict_chunk(self, history):
        return np.zeros((self.manifest.chunk_size, 7))


def test_baseline_arm_and_endpoint_over_the_same_windows_whatever_k():
    ramp = _ramp(4, 2)
    cand, base = ZeroPolicy(ramp.manifest), ZeroPolicy(_ramp(1, 1).manifest)
    r = GATE.run(context("sequence_replay", "windows = 1\nhorizon_steps = 5", candidate=cand, baseline=base))
    m, b = r.metrics, r.baseline_metrics
    assert sorted(b) == sorted(m) and r.details["baseline"]["contract"]["chunk_size"] == 1
    # Both arms send zero motion on the same ticks, so their endpoint error over the same
    # 5-tick windows is the expert's own displacement there (before, K=4/H_e=2 was scored over
    # 2-tick chunk segments and K=1 over single ticks).
    w = world()
    ep = w.release.split_episodes("test")[0]
    expert = read_frames(w.release_path, [w.release.task_card.action_key], [ep]).columns[
        w.release.task_card.action_key].astype(np.float64)
    want = np.mean([np.linalg.norm(POS_SCALE * expert[t:t + 5, :3].sum(0)) for t in range(0, len(expert), 5)])
    assert m["endpoint_error_m"] == pytest.approx(want) and b["endpoint_error_m"] == pytest.approx(want)
