"""The offline gate on a tiny hand-written parquet: masking, per-dim/phase errors, endpoint,
saturation, and both arms scored on what their executors send on the same frames and ticks."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ilgate.gates.base import GateConfig, RunContext
from ilgate.gates.offline import OfflineGate, OfflineOptions, SplitFrames, score
from ilgate.gates.timing import TimingOptions, derive_contract
from ilgate.release.manifest import TaskCard
from ilgate.verdicts import Threshold

from .fakes import FakePolicy, fake_manifest

DIMS = ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]
PHASES = ["acquire", "grasp", "transport"]
LENGTHS = {0: 6, 1: 5, 2: 4}  # episode 0 is train, 1 and 2 test
TEST = [1, 2]


def expert(e: int, t: int) -> np.ndarray:
    a = np.full(7, 0.1 * e + 0.01 * t)
    a[6] = 1.0  # the gripper is binary: saturated by design, excluded from saturation_rate
    return a


def _fsl(rows, dtype):
    arr = np.asarray(rows, dtype=dtype)
    return pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1)), arr.shape[1])


@pytest.fixture
def release(tmp_path):
    rows = [(e, t) for e, n in LENGTHS.items() for t in range(n)]
    table = pa.table({
        "episode_index": pa.array([e for e, _ in rows], pa.int64()),
        "frame_index": pa.array([t for _, t in rows], pa.int64()),
        "action": _fsl([expert(e, t) for e, t in rows], np.float32),
        "observation.state": _fsl([[e, t, LENGTHS[e]] for e, t in rows], np.float32),
        "observation.environment_state": _fsl([[0.0, 1.0] for _ in rows], np.float32),
        "phase": _fsl([[min(t // 2, 2)] for _, t in rows], np.int64),
    })
    (tmp_path / "data/chunk-000").mkdir(parents=True)
    # Written out of order: the gate must sort by (episode, frame) itself.
    pq.write_table(table.take(np.random.default_rng(0).permutation(len(rows))),
                   tmp_path / "data/chunk-000/file-000.parquet")
    card = TaskCard(task="lift", env_name="Lift", controller="OSC_POSE", fps=20, action_key="action",
                    action_semantics="proposal", state_key="observation.state",
                    env_state_key="observation.environment_state", action_names=DIMS, phases=PHASES)
    std = SimpleNamespace(mean=[0.0, 0.0, 0.0], std=[1.0, 1.0, 1.0])
    actions = SimpleNamespace(mean=[0.0] * 7, std=[1.0] * 7, min=[-1.0] * 7, max=[1.0] * 7)
    return SimpleNamespace(release_id="rel-x", task_card=card, schema_={"phase": {}}, path=tmp_path,
                           split_episodes=lambda s: TEST if s == "test" else [0],
                           stats=SimpleNamespace(digest="d", features={"observation.state": std,
                                                                       "action": actions}),
                           splits=SimpleNamespace(held_out={}), episodes=[])


def oracle(k: int, offset: np.ndarray | None = None, garbage: float = 1.4):
    """Predicts the expert exactly on valid steps, ``garbage`` past the episode's end (inside the
    executor's action bound, 1.5, or it would refuse the whole chunk)."""
    def fn(history):
        e, t, n = (int(v) for v in history[-1]["observation.state"])
        return np.stack([expert(e, t + j) + (offset if offset is not None else 0) if t + j < n
                         else np.full(7, garbage) for j in range(k)])
    return fn


def frames(release):
    return SplitFrames(release, release.path, ["observation.state", "observation.environment_state"])


def scored(policy, release, rows, opts=None):
    """score() under the policy's own contract (no state check: the fake states jump by design)."""
    f = frames(release)
    c = derive_contract(policy.manifest, release, release.path, "observation.state",
                        TimingOptions(state_threshold=None))
    return score(policy, c, f, rows, opts or OfflineOptions(), release, PHASES, "observation.state")


def test_split_frames_are_the_sorted_test_split(release):
    f = frames(release)
    assert len(f) == 9 and f.episode.tolist() == [1] * 5 + [2] * 4
    assert f.obs["observation.state"][:, 1].tolist() == [0, 1, 2, 3, 4, 0, 1, 2, 3]
    actions, valid, phase = f.target(3, 4)  # episode 1, frame 3 of 5
    assert valid.tolist() == [True, True, False, False]
    assert phase.tolist()[:2] == [1, 2]
    assert len(f.history(6, 4)) == 2  # episode 2, frame 1: history never crosses into episode 1
    assert f.history(6, 4)[0]["observation.state"][1] == 0


def test_padded_steps_are_masked_out(release):
    f = frames(release)
    rows = np.arange(len(f))
    policy = FakePolicy(fake_manifest("c", chunk_size=3, n_action_steps=2), fn=oracle(3))
    m, extra = scored(policy, release, rows, OfflineOptions(horizon_steps=3))
    # (the dataset stores float32: "zero" is float32 rounding; a padded step would add ~1.3)
    assert max(m["action_l1"], m["action_l2"], m["endpoint_error_m"], m["predicted_l1"]) < 1e-6
    # 3-tick windows. Episode 1 (5 frames): frame 3 loses 1 tick, frame 4 loses 2;
    # episode 2 (4 frames): 1 + 2.
    assert m["masked_steps"] == 6 and m["valid_steps"] == 9 * 3 - 6 and m["fallback_steps"] == 0
    assert m["saturation_rate"] == 0 and m["expert_saturation_rate"] == 0
    assert sum(extra["phase_frames"].values()) == m["valid_steps"]
    assert policy.resets == len(rows)  # each row's chunk is predicted once, however many windows ask for it


def test_errors_per_dimension_phase_and_endpoint(release):
    f = frames(release)
    rows = np.arange(len(f))
    offset = np.zeros(7)
    offset[0] = 0.1
    policy = FakePolicy(fake_manifest("c", chunk_size=3, n_action_steps=2), fn=oracle(3, offset))
    m, _ = scored(policy, release, rows, OfflineOptions(position_scale_m=0.05, horizon_steps=2))
    assert m["action_l1.dim.dx"] == pytest.approx(0.1, rel=1e-5)
    assert m["action_l2.dim.dx"] == pytest.approx(0.1, rel=1e-5)
    assert m["action_l1.dim.dy"] < 1e-6 and m["action_l1.dim.gripper"] < 1e-6
    assert m["action_l1"] == pytest.approx(0.1 / 7, rel=1e-4)
    assert m["action_l2"] == pytest.approx(np.sqrt(0.01 / 7), rel=1e-4)
    for p in PHASES:
        assert m[f"action_l1.phase.{p}"] == pytest.approx(0.1 / 7, rel=1e-4)
    # endpoint: 2 executed ticks × 0.1 × 5 cm = 1 cm, except the last frame of each episode (1 tick).
    assert m["endpoint_error_m"] == pytest.approx((7 * 0.01 + 2 * 0.005) / 9, rel=1e-4)
    assert m["endpoint_horizon"] == 2


def test_saturation_counts_arm_dimensions_only(release):
    f = frames(release)
    policy = FakePolicy(fake_manifest("c"), fn=lambda h: np.array([[1.0, 0, 0, 0, 0, 0, 1.0]]))
    m, _ = scored(policy, release, np.arange(len(f)))
    assert m["saturation_rate"] == pytest.approx(1 / 6)


def test_only_the_executed_rows_count_and_every_arm_does_the_same_work(release):
    rows = np.arange(len(frames(release)))
    # K=4, H_e=2 with rows 2 and 3 far off: the executor never sends them (a new chunk comes
    # every 2 ticks), so the executed error is zero while the prediction's tail is not.
    tail = oracle(4)

    def off_tail(history):
        chunk = tail(history)
        chunk[2:] -= 0.5
        return chunk

    chunked = FakePolicy(fake_manifest("c", stage="chunked", chunk_size=4, n_action_steps=2), fn=off_tail)
    bc = FakePolicy(fake_manifest("b"), fn=oracle(1))
    opts = OfflineOptions(horizon_steps=4)
    m, _ = scored(chunked, release, rows, opts)
    b, _ = scored(bc, release, rows, opts)
    assert m["action_l1"] < 1e-6 and m["predicted_l1"] > 0.1
    # The same ticks and the same endpoint horizon for K=4 and K=1.
    assert (m["valid_steps"], m["endpoint_horizon"]) == (b["valid_steps"], b["endpoint_horizon"]) == (24, 4)
    assert b["action_l1"] < 1e-6 and m["endpoint_error_m"] < 1e-6 and b["endpoint_error_m"] < 1e-6


def _ctx(release, tmp_path, cand, base, opts, thresholds=()):
    cfg = GateConfig(name="offline", owner="dataset/processors", options=opts, thresholds=tuple(thresholds))
    proc = SimpleNamespace(processor_id="proc-x", stats_digest="d", golden=SimpleNamespace(frames=[]),
                           observation_keys=["observation.state", "observation.environment_state"],
                           state_key="observation.state", env_state_key="observation.environment_state",
                           action_key="action")
    return RunContext(workspace=None, candidate=cand, baseline=base, release=release,
                      release_path=release.path, processor=proc, config=cfg, seeds=(7,), episodes=None,
                      artifacts_dir=tmp_path / "rep/artifacts/offline", report_dir=tmp_path / "rep")


def test_gate_scores_both_arms_on_the_same_frames(release, tmp_path, monkeypatch):
    monkeypatch.setattr("ilgate.gates.offline.verify_inputs", lambda ctx: [])
    cand = FakePolicy(fake_manifest("c", chunk_size=3, n_action_steps=3), fn=oracle(3))
    offset = np.full(7, 0.2)
    base = FakePolicy(fake_manifest("b"), fn=oracle(1, offset))
    seen = {"c": [], "b": []}
    for p, name in ((cand, "c"), (base, "b")):
        fn = p.fn
        p.fn = lambda h, fn=fn, name=name: seen[name].append(tuple(h[-1]["observation.state"])) or fn(h)
    opts = OfflineOptions(frames=5, trace_frames=3, seed=7)
    result = OfflineGate().run(_ctx(release, tmp_path, cand, base, opts, (
        Threshold(metric="action_l1", upper=0.05),
        Threshold(metric="action_l1", direction="lower_is_better", relative=0.0))))
    # BC asks for a chunk on every tick, the K=3 candidate every third: the frames each
    # conditioned on differ, the frames and ticks they are scored on do not.
    assert set(seen["c"]) <= set(seen["b"])
    assert result.status == "pass"
    assert result.metrics["frames"] == 5 and result.baseline_metrics["frames"] == 5
    assert result.metrics["valid_steps"] == result.baseline_metrics["valid_steps"]
    contracts = result.details["executed"]["contract"]
    assert (contracts["candidate"]["request_every"], contracts["baseline"]["request_every"]) == (3, 1)
    assert result.baseline_metrics["action_l1"] == pytest.approx(0.2, rel=1e-4)
    assert [t.verdict for t in result.thresholds] == ["pass", "pass"]
    trace = result.details["trace"]
    assert trace["episode"] == 1 and trace["frame_index"] == [0, 2, 4]
    assert np.allclose(trace["candidate"], trace["expert"], atol=1e-6)
    assert result.details["sample"] == {"seed": 7, "frames": 5, "available": 9, "episodes": 2}
    assert result.artifacts[0].path == "artifacts/offline/sample.json"
    assert result.metrics["integrity_problems"] == 0
    assert "golden batch (0 frames) recomputed: all match" in result.evidence["golden_batch"]


def test_integrity_problem_fails_the_gate_whatever_the_thresholds(release, tmp_path, monkeypatch):
    monkeypatch.setattr("ilgate.gates.offline.verify_inputs",
                        lambda ctx: ["processor proc-x: golden batch: episode 0 frame 0: action differs"])
    cand = FakePolicy(fake_manifest("c", chunk_size=3), fn=oracle(3))
    result = OfflineGate().run(_ctx(release, tmp_path, cand, None, OfflineOptions(frames=3, trace_frames=0),
                                    (Threshold(metric="action_l1", upper=1.0),)))
    assert result.status == "fail" and result.metrics["integrity_problems"] == 1
    assert result.reason.startswith("1 integrity problem(s): processor proc-x: golden batch")
    assert result.evidence["golden_batch"].startswith("open: 1 problem(s)")
    assert result.details["trace"] is None
    assert result.evidence["act_gain_separated"] == "not applicable: candidate stage bc"

