"""The logged plant (issue 20, a promotion path without a simulator): delay_drop and shadow on the
recorded held-out episodes, open loop. Worlds: ilgate's own OSC release (synthetic, 12 episodes) and
a LeRobot team's 6-joint SO-100-style release with a robot card (absolute joint positions, degrees),
each frozen and trained tiny once per module."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import ilgate.gates.logged as logged
import ilgate.gates.logged_delay_drop as logged_delay_drop
from ilgate.gates import GATES
from ilgate.gates.base import RunContext
from ilgate.gates.config import parse_gate_text
from ilgate.gates.timing import TimingOptions, timing_contract
from ilgate.verdicts import GateStatus

ACT_TINY = {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1}
TRAIN_TINY = {"steps": 4, "batch_size": 8, "val_every": 2}
SO100_CARD = 'action_kind = "joint_position"\nunits = "deg"\ngrippers = ["gripper"]\n'
GRID = 'plant = "logged"\nlatency_steps = [0, 2, 3]\ndrop_rates = [0.0, 0.5]\nmeasure_latency = false'


@dataclass(frozen=True)
class World:
    ws: Any
    release: Any
    release_path: Path
    processor: Any
    chunked: Any  # K=4, H_e=2
    bc: Any | None  # K=1


def build(root: Path, source: Path, card: str | None, stages: tuple[str, ...]) -> World:
    from ilgate.policies.checkpoint import load_checkpoint
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import FreezeOptions, freeze_dataset, load_release
    from ilgate.train.loop import train
    from ilgate.workspace import init_workspace

    ws = init_workspace(root / "ws")
    opts = FreezeOptions()
    if card is not None:
        (root / "robot.toml").write_text(card)
        opts = FreezeOptions(robot_card=root / "robot.toml")
    release = freeze_dataset(ws, source, opts)
    proc = freeze_processor(ws, release.release_id)
    loaded = {}
    for stage in stages:
        extra = {"chunk_size": 4, "n_action_steps": 2} if stage == "chunked" else {}
        m = train(
            ws,
            stage,
            release.release_id,
            proc.processor_id,
            {"policy": {**ACT_TINY, **extra}, "train": TRAIN_TINY},
            progress=False,
        )
        loaded[stage] = load_checkpoint(ws, m.checkpoint_id)
    release, path = load_release(ws, release.release_id)
    return World(ws, release, Path(path), proc, loaded["chunked"], loaded.get("bc"))


@pytest.fixture(scope="module")
def osc(tmp_path_factory) -> World:
    from ilgate.release.synthetic import write_ilgate_dataset

    root = tmp_path_factory.mktemp("logged-osc")
    return build(root, write_ilgate_dataset(root / "source", 12, lengths=[30] * 12), None, ("chunked", "bc"))


@pytest.fixture(scope="module")
def so100(tmp_path_factory) -> World:
    from ilgate.release.synthetic import write_so100_dataset

    root = tmp_path_factory.mktemp("logged-so100")
    return build(root, write_so100_dataset(root / "source"), SO100_CARD, ("chunked",))


def context(
    w: World, name: str, options: str = "", thresholds: str = "", *, candidate: Any = None
) -> RunContext:
    text = f'[ladder]\nname = "test"\n\n[[gate]]\nname = "{name}"\n{options}\n{thresholds}\n'
    cfg = parse_gate_text(text, registry=GATES).gates[0]
    report = Path(tempfile.mkdtemp(prefix="report-", dir=w.ws.root))
    return RunContext(
        workspace=w.ws,
        candidate=candidate or w.chunked,
        baseline=None,
        release=w.release,
        release_path=w.release_path,
        processor=w.processor,
        config=cfg,
        seeds=(),
        episodes=None,
        artifacts_dir=report / "artifacts" / name,
        report_dir=report,
    )


class Replayer:
    """An "expert replay" policy: the recorded actions from the frame it is shown (K rows)."""

    def __init__(self, w: World, like: Any, offset: float = 0.0):
        self.manifest, self.offset = like.manifest, offset
        episodes = logged.recorded_episodes(context(w, "delay_drop", GRID))
        key = w.processor.state_key if w.processor is not None else w.release.task_card.state_key
        self.key = key
        self.rows = {ep.obs[key][t].tobytes(): (ep, t) for ep in episodes for t in range(ep.length)}

    def reset(self) -> None:
        pass

    def predict_chunk(self, history):
        ep, t = self.rows[np.asarray(history[-1][self.key]).tobytes()]
        k = self.manifest.chunk_size
        idx = np.minimum(t + np.arange(k), ep.length - 1)
        return ep.action[idx] + self.offset  # (K, A)


def test_the_logged_plant_replays_frames_in_order_and_ignores_the_action(osc):
    ctx = context(osc, "delay_drop", GRID)
    ep = logged.recorded_episodes(ctx)[0]
    plant = logged.LoggedPlant(ep)
    first = plant.reset()
    assert sorted(first.obs) == sorted(osc.processor.observation_keys)
    np.testing.assert_array_equal(first.state, ep.state[0])
    assert first.phase == osc.release.task_card.phases[0] and not first.done
    shown, t = [first], 0
    while not shown[-1].done:
        junk = np.full(ep.action.shape[1], 1e3 * (t + 1))  # whatever is sent, the next frame is recorded
        shown.append(plant.step(junk))
        t += 1
    assert t == ep.length and len(plant.sent) == ep.length
    for i, s in enumerate(shown[:-1]):
        np.testing.assert_array_equal(s.state, ep.state[i])
        assert s.phase == ep.phases[i]
    np.testing.assert_array_equal(plant.recorded, ep.action)
    assert plant.sent[2][0] == 3e3
    with pytest.raises(Exception, match="past its last frame"):
        plant.step(junk)


def test_delay_drop_logged_reports_deadline_misses_and_holds_the_invariant(osc):
    r = GATES["delay_drop"].measure(context(osc, "delay_drop", GRID)).result
    m, d = r.metrics, r.details
    assert r.status == GateStatus.PASS and d["plant"] == "logged"
    assert "success_rate.nominal" not in m and not any(k.startswith("success") for k in m)
    assert logged.NO_SUCCESS in r.evidence["reported_together"] and d["note"] == logged.NO_SUCCESS
    assert m["invariant_violations"] == 0 and m["ticks_checked"] > 0
    # K=4, H_e=2: the deadline is 2 ticks; 3 ticks of latency misses every delivered chunk.
    assert m["deadline_miss_rate.lat0_drop00"] == 0 and m["deadline_miss_rate.lat3_drop00"] == 1.0
    assert m["deadline_miss_rate.lat2_drop00"] == 0
    assert m["underrun_rate.lat3_drop00"] > m["underrun_rate.nominal"] == 0
    for cell in ("lat0_drop00", "lat2_drop50", "lat3_drop50"):
        for key in (
            "action_l1",
            "stale_rejections",
            "underrun_rate",
            "fallback_activations",
            "action_age_p95_s",
        ):
            assert f"{key}.{cell}" in m
    assert m["action_l1.nominal"] > 0 and m["action_l1_increase.in_budget"] >= 0
    summary = GATES["delay_drop"].summarize(r, Path("."))
    assert [p.latency_steps for p in summary.profiles] == [0, 0, 2, 2, 3, 3]
    assert GATES["delay_drop"].tables(r.model_dump(mode="json"))[0][0].startswith("Delay/drop on the logged")


def test_plain_bc_fails_an_in_budget_latency_it_cannot_absorb(osc):
    """One tick of latency is inside a one-step policy's deadline, but its one row was for the tick it
    observed: every tick runs the fallback, and the action error bound trips."""
    grid = 'plant = "logged"\nlatency_steps = [0, 1]\ndrop_rates = [0.0]\nmeasure_latency = false'
    bound = '[[gate.threshold]]\nmetric = "action_l1_increase.in_budget"\nupper = 0.25'
    ok = (
        GATES["delay_drop"]
        .measure(context(osc, "delay_drop", grid.replace("[0, 1]", "[0, 2]"), bound))
        .result
    )
    assert ok.status == GateStatus.PASS, ok.reason  # K=4, H_e=2 absorbs two ticks
    r = GATES["delay_drop"].measure(context(osc, "delay_drop", grid, bound, candidate=osc.bc)).result
    assert r.details["profiles"]["lat1_drop00"]["in_budget"] and r.metrics["underrun_rate.lat1_drop00"] == 1.0
    assert r.status == GateStatus.FAIL and "action_l1_increase.in_budget" in r.reason
    assert r.metrics["invariant_violations"] == 0


def test_a_violation_fails_the_logged_gate_whatever_the_thresholds(osc, monkeypatch):
    real = logged_delay_drop.replay

    def broken(*args, **kwargs):
        out = real(*args, **kwargs)
        out.run.violations.append("t=0.1: chunk 'x' executed after it was dropped (stale)")
        return out

    monkeypatch.setattr(logged_delay_drop, "replay", broken)
    r = GATES["delay_drop"].measure(context(osc, "delay_drop", GRID)).result
    injected = len(r.details["episodes"]) * 6  # one per episode and profile
    assert r.status == GateStatus.FAIL and r.reason.startswith(f"hard invariant: {injected} executed action")
    assert "EXECUTED" in r.evidence["no_expired_chunk"]


def test_the_recorded_actions_replayed_have_no_error(osc):
    r = (
        GATES["delay_drop"]
        .measure(context(osc, "delay_drop", GRID, candidate=Replayer(osc, osc.chunked)))
        .result
    )
    assert r.metrics["action_l1.nominal"] == pytest.approx(0.0, abs=1e-6)
    assert (
        r.metrics["action_l1.lat3_drop00"] > 0.1
    )  # the fallback's zero motion is not what the operator sent


SHADOW = 'source = "logged"\nrequest_ticks = 2'


def test_shadow_logged_passes_the_recorded_actions_and_flags_a_policy_far_from_them(osc):
    gate = GATES["shadow"]
    expert = gate.measure(context(osc, "shadow", SHADOW, candidate=Replayer(osc, osc.chunked))).result
    m = expert.metrics
    assert expert.status == GateStatus.PASS and expert.details["driver"] == "recorded operator"
    assert m["divergence_max"] == pytest.approx(0.0, abs=1e-6) and m["gripper_disagreement_rate"] == 0
    # Requests there are come from the held-out calibration epochs' shifted states (OOD), not from it.
    assert sum(e["request_reasons"]["divergence"] for e in expert.details["episodes"]) == 0
    # The held-out operator itself leaves the train action range (episodes 9-11 are offset): a class
    # the recorded stream raises is not new, and replaying it exits exactly as often.
    assert m["new_safety_event_classes"] == 0
    assert m["action_envelope_exits"] == sum(e["recorded_envelope_exits"] for e in expert.details["episodes"])
    assert m["invariant_violations"] == 0 and "baseline_success_rate" not in m
    assert logged.NO_SUCCESS in expert.evidence["reported_together"]
    far = gate.measure(
        context(
            osc,
            "shadow",
            SHADOW,
            '[[gate.threshold]]\nmetric = "intervention_requests_per_episode"\nupper = 0.5',
            candidate=Replayer(osc, osc.chunked, offset=0.4),
        )
    ).result
    f = far.metrics
    # Flagged from start to end: one long request per episode.
    assert f["divergence_p50"] > 0.5 and f["intervention_requests_per_episode"] == 1
    assert f["intervention_tick_rate"] > 0.9
    assert sum(e["request_reasons"]["divergence"] for e in far.details["episodes"]) > 0
    assert f["action_envelope_exit_rate"] > m["action_envelope_exit_rate"]
    assert far.status == GateStatus.FAIL and "intervention_requests_per_episode" in far.reason
    # Far outside what the executor accepts (|a| > action_bound): every chunk refused, a new class.
    wild = gate.measure(
        context(
            osc,
            "shadow",
            SHADOW,
            '[[gate.threshold]]\nmetric = "new_safety_event_classes"\nupper = 0',
            candidate=Replayer(osc, osc.chunked, offset=3.0),
        )
    ).result
    assert wild.metrics["candidate_underrun_rate"] == 1.0 and wild.details["safety_classes"]["new"] == [
        "action_bounds"
    ]
    assert wild.status == GateStatus.FAIL and wild.metrics["invariant_violations"] == 0
    summary = gate.summarize(far, Path("."))
    assert summary.projection_rate is None and summary.request_ticks == 2


def test_so100_joint_positions_on_the_logged_plant(so100):
    """Absolute joint targets in degrees: the fallback holds the first recorded command, the errors are
    in train std, the gripper is judged against its train range's midpoint, the card's names label it.
    """
    ctx = context(so100, "delay_drop", GRID)
    c = timing_contract(ctx, TimingOptions())
    assert c.executor.absolute and c.space.grippers == ("gripper",)
    r = GATES["delay_drop"].measure(ctx).result
    assert r.status == GateStatus.PASS and r.metrics["invariant_violations"] == 0
    assert r.metrics["deadline_miss_rate.lat3_drop00"] == 1.0 and r.metrics["underrun_rate.nominal"] == 0
    assert r.details["contract"]["action_units"] == ["deg"] * 6
    replayer = Replayer(so100, so100.chunked)
    held = GATES["delay_drop"].measure(context(so100, "delay_drop", GRID, candidate=replayer)).result
    # The operator's own held-out commands: exact where the executor runs them; the few it refuses
    # leave the train range + 25 % box (a 10-episode release's range is narrow) and the fallback holds.
    assert set(held.details["profiles"]["lat0_drop00"]["rejections"]) <= {"action_bounds"}
    assert held.metrics["action_l1.nominal"] == pytest.approx(0.0, abs=0.05)
    s = GATES["shadow"].measure(context(so100, "shadow", SHADOW, candidate=replayer))
    assert s.result.metrics["divergence_p50"] == pytest.approx(0.0, abs=1e-5)
    assert s.result.details["units"]["divergence"].startswith("train std, norm over ['shoulder_pan'")
    assert s.result.details["units"]["gripper"].startswith("side of {'gripper': ")


def test_the_logged_options_need_no_simulator(so100):
    from ilgate.errors import ConfigError
    from ilgate.gates.config import check_for_release

    logged_file = parse_gate_text(
        '[ladder]\nname = "t"\n[[gate]]\nname = "delay_drop"\nplant = "logged"\n'
        '[[gate]]\nname = "shadow"\nsource = "logged"\n', registry=GATES)
    check_for_release(logged_file, so100.release)  # the SO-100 release has no simulator: accepted
    sim_file = parse_gate_text('[ladder]\nname = "t"\n[[gate]]\nname = "shadow"\n', registry=GATES)
    with pytest.raises(ConfigError, match=r"gate\[0\] \(shadow\) needs a simulator"):
        check_for_release(sim_file, so100.release)
