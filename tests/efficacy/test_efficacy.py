"""gate efficacy on a tiny gate file whose clean arm is the scripted expert: every perturbation is
caught, by the gate that owns it; the table, the JSON and the report say so. A checkpoint whose
gates cannot run is one Error line, exit 1, nothing written."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.efficacy import run as efficacy
from ilgate.efficacy.perturb import (
    CAMERA_FAMILIES,
    OWNER,
    STEERING_FAMILIES,
    DelayedActions,
    DiscontinuousChunks,
    FrozenAction,
    ObservationNoise,
)
from ilgate.efficacy.table import render_text
from ilgate.errors import ConfigError
from ilgate.gates.delay_drop import DelayDropOptions
from ilgate.gates.runner import load_inputs
from ilgate.gates.sequence_replay import SequenceReplayOptions
from ilgate.gates.shadow import ShadowOptions
from ilgate.release.frames import read_frames
from ilgate.sim import envs
from ilgate.sim.tasks import get_task

from ..gates.timing_world import world

pytestmark = [pytest.mark.sim, pytest.mark.slow]
cli = CliRunner()

# Every threshold the expert clears with room and each perturbation's owner can fail it on.
TINY = """
[ladder]
name = "efficacy-test"
allow_first_approval = true

[[gate]]
name = "offline"
frames = 24
trace_frames = 0
  [[gate.threshold]]
  metric = "action_l1"
  upper = 0.005
  note = "the expert's own actions score 0"

[[gate]]
name = "sequence_replay"
windows = 1
max_ticks = 60
  [[gate.threshold]]
  metric = "invariant_violations"
  upper = 0
  note = "hard invariant: no executed action from an expired or rejected chunk"
  [[gate.threshold]]
  metric = "endpoint_error_m"
  upper = 0.001
  [[gate.threshold]]
  metric = "jerk.boundary_vs_expert"
  upper = 2.0

[[gate]]
name = "simulation"
seed = 4000000
episodes = 2
horizon = 120
  [[gate.threshold]]
  metric = "success_rate"
  lower = 0.5
  [[gate.threshold]]
  metric = "invariant_violations"
  upper = 0
  note = "hard invariant"

[[gate]]
name = "delay_drop"
seed = 4100000
episodes = 1
horizon = 120
latency_steps = [0, 2]
drop_rates = [0.0]
measure_latency = false
  [[gate.threshold]]
  metric = "deadline_miss_rate.max"
  upper = 0
  [[gate.threshold]]
  metric = "success_loss.in_budget"
  upper = 0.5
  [[gate.threshold]]
  metric = "invariant_violations"
  upper = 0
  note = "hard invariant"

[[gate]]
name = "shadow"
seed = 4200000
episodes = 1
horizon = 60
operator = "direct"
  [[gate.threshold]]
  metric = "new_safety_event_classes"
  upper = 0
  [[gate.threshold]]
  metric = "intervention_requests_per_episode"
  upper = 1
  [[gate.threshold]]
  metric = "invariant_violations"
  upper = 0
  note = "hard invariant"

[[gate]]
name = "hardware_card"
  [[gate.threshold]]
  metric = "abort_thresholds_missing"
  upper = 0
  note = "hard invariant (structural): fails only when delay_drop or shadow did not run"
"""


class ExpertBacked:
    """The scripted expert as a policy. In a rollout (a simulator the gate made is open) it acts on
    that simulator and holds its action for the chunk; on recorded frames (offline, sequence
    replay: none open) it answers the recorded actions that follow the nearest recorded frame
    (train-std units), which for the release's own frames is the frame itself."""

    def __init__(self, manifest, live: list, w):
        self.manifest, self.live, self.expert = manifest, live, None
        proc = w.processor
        self.keys = list(proc.observation_keys)
        data = read_frames(
            w.release_path, [*self.keys, proc.action_key], [e.episode_index for e in w.release.episodes]
        )
        self.mean = np.concatenate([np.asarray(proc.stats[k].mean) for k in self.keys])
        self.std = np.concatenate([np.asarray(proc.stats[k].std) for k in self.keys])
        self.x = self._z({k: data.columns[k] for k in self.keys})  # (N, D)
        self.actions = data.columns[proc.action_key].astype(np.float64)  # (N, A)
        self.end = np.repeat(data.starts + data.lengths, data.lengths)  # (N,) one past each row's episode

    def _z(self, obs) -> np.ndarray:
        return (np.concatenate([np.asarray(obs[k], np.float64).reshape(len(np.atleast_2d(obs[k])), -1)
                                for k in self.keys], axis=1) - self.mean) / self.std

    def reset(self):
        self.expert = None

    def predict_chunk(self, history):
        k = self.manifest.chunk_size
        if self.live:
            env = self.live[-1]
            if self.expert is None:
                self.expert = get_task("lift").make_expert("direct")
                self.expert.reset(env)
            return np.tile(self.expert.act(env)[0], (k, 1))  # (K, 7)
        z = self._z({key: np.atleast_2d(history[-1][key]) for key in self.keys})[0]  # (D,)
        row = int(np.argmin(((self.x - z) ** 2).sum(1)))
        return self.actions[np.minimum(row + np.arange(k), self.end[row] - 1)]  # (K, A)

    def select_action(self, obs):
        return self.predict_chunk([obs])[0]


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    w = world()
    gate_file = tmp_path_factory.mktemp("efficacy") / "tiny.toml"
    gate_file.write_text(TINY)
    live: list = []
    real = envs.make_env

    def make(*a, **kw):
        env = real(*a, **kw)
        close = env.close

        def closing():
            if env in live:
                live.remove(env)
            close()
        env.close = closing
        live.append(env)
        return env

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(envs, "make_env", make)
        inputs = load_inputs(w.ws, w.chunked.manifest.checkpoint_id, None, gate_file)
        inputs = replace(inputs, candidate=ExpertBacked(w.chunked.manifest, live, w))
        out = efficacy.measure(inputs, reseeds=1)
    return out, out.record()


def test_the_expert_passes_and_every_perturbation_is_caught_by_its_owner(measured):
    out, rec = measured
    assert rec["clean"]["caught_by"] == [], rec["clean"]["catches"]
    finals = {a.family: a for a in out.deciding_arms()}
    # a state-based checkpoint has no camera to perturb, an unsteered one no world or value model
    assert set(finals) == set(OWNER) - CAMERA_FAMILIES - STEERING_FAMILIES
    for family, arm in finals.items():
        assert arm.caught_by_owner, (family, arm.caught_by, arm.catches)
        head = arm.headline()
        assert head.gate == OWNER[family].name and head.threshold
    assert rec["targets"]["clean_passes"] and not rec["targets"]["uncaught"]
    assert not rec["targets"]["caught_but_not_by_owner"]


def test_json_has_the_issues_shape(measured):
    _, rec = measured
    assert set(rec) >= {"clean", "perturbations"}
    for p in rec["perturbations"]:
        assert set(p) >= {"name", "owner", "caught_by", "threshold", "value"}
        assert p["owner"] == OWNER[p["family"]].name
    names = [p["name"] for p in rec["perturbations"]]
    assert "slow_inference" in names and "frozen_action" in names


def test_graded_families_stop_at_the_smallest_severity_their_owner_catches(measured):
    _, rec = measured
    for family in ("delayed_actions", "obs_noise"):
        g = rec["graded"][family]
        tried = [p for p in rec["perturbations"] if p["family"] == family]
        assert [p["severity"] for p in tried] == g["tried"]
        assert tried[-1]["caught_by_owner"] and not any(p["caught_by_owner"] for p in tried[:-1])
        assert g["smallest_caught_by_owner"] == tried[-1]["severity"]


def test_slow_inference_is_the_fault_profile_and_misses_every_deadline(measured):
    _, rec = measured
    slow = next(p for p in rec["perturbations"] if p["name"] == "slow_inference")
    miss = [c for c in slow["catches"] if c["threshold"] == "deadline_miss_rate.max <= 0"]
    assert miss and miss[0]["value"] == 1.0 and miss[0]["gate"] == "delay_drop"


def test_coverage_and_report(measured):
    out, rec = measured
    cov = {c["threshold"]: c for c in rec["coverage"]}
    assert cov["offline: action_l1 <= 0.005"]["hit_by"]
    assert cov["sequence_replay: invariant_violations <= 0"]["hard_invariant"]
    assert rec["false_reject"]["runs"] == 2 and rec["false_reject"]["rejected"] == 0
    saved = json.loads((out.report_dir / "efficacy.json").read_text())
    assert [(p["name"], p["caught_by"], p["threshold"]) for p in saved["perturbations"]] == \
        [(p["name"], p["caught_by"], p["threshold"]) for p in rec["perturbations"]]
    md = (out.report_dir / "efficacy.md").read_text()
    assert "| perturbation | what | owner | caught by | threshold | value |" in md
    text = render_text(rec)
    print(text)
    assert "targets met" in text and "slow_inference" in text


def test_stateless_perturbations_are_functions_of_the_observation():
    class Ramp:
        manifest = None

        def reset(self):
            pass

        def predict_chunk(self, history):
            return np.arange(4 * 7, dtype=np.float64).reshape(4, 7) / 28.0  # (K, A)

    obs = {"observation.state": np.linspace(0, 1, 9)}
    delayed = DelayedActions(Ramp(), 2).predict_chunk([obs])
    assert np.array_equal(delayed[[0, 1, 2, 3]], Ramp().predict_chunk([obs])[[0, 0, 0, 1]])
    jumpy = DiscontinuousChunks(Ramp())
    assert np.array_equal(jumpy.predict_chunk([obs]), jumpy.predict_chunk([obs]))
    seen = []
    noisy = ObservationNoise(
        type("Spy", (Ramp,), {"predict_chunk": lambda s, h: seen.append(h) or np.zeros((4, 7))})(),
        0.5,
        {"observation.state": np.ones(9)},
    )
    noisy.predict_chunk([obs]), noisy.predict_chunk([obs])
    assert np.array_equal(seen[0][0]["observation.state"], seen[1][0]["observation.state"])
    assert not np.array_equal(seen[0][0]["observation.state"], obs["observation.state"])
    frozen = FrozenAction(Ramp())
    first = frozen.predict_chunk([obs])
    assert np.all(first == first[0]) and np.array_equal(frozen.predict_chunk([obs]), first)


def test_gates_that_cannot_run_are_one_error_line_and_nothing_is_written(monkeypatch):
    w = world()
    monkeypatch.chdir(w.ws.root)
    monkeypatch.setattr(efficacy.tasks, "TASKS", {})
    before = sorted(p.name for p in w.ws.reports.iterdir())
    scratch_before = sorted(p.name for p in w.ws.scratch().iterdir())
    r = cli.invoke(app, ["gate", "efficacy", "--checkpoint", w.chunked.manifest.checkpoint_id])
    assert r.exit_code == 1
    # (lerobot prints "Loading weights ..." while the checkpoint loads; the error is one line)
    errors = [line for line in r.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and "Traceback" not in r.output, r.output
    assert errors[0].startswith("Error: gate efficacy: the gates cannot run on checkpoint ")
    assert "has no simulator" in errors[0]
    assert sorted(p.name for p in w.ws.reports.iterdir()) == before
    assert sorted(p.name for p in w.ws.scratch().iterdir()) == scratch_before


def test_an_unknown_checkpoint_is_one_error_line(monkeypatch):
    w = world()
    monkeypatch.chdir(w.ws.root)
    r = cli.invoke(app, ["gate", "efficacy", "--checkpoint", "ckpt-0000000000000000"])
    out = r.output.strip()
    assert r.exit_code == 1 and out.startswith("Error: no checkpoint") and len(out.splitlines()) == 1


def test_reseeded_gate_files_move_every_seed():
    w = world()
    inputs = load_inputs(w.ws, w.chunked.manifest.checkpoint_id, None, None)
    moved = efficacy.reseeded(inputs.ladder, 2)
    for before, after in zip(inputs.ladder.gates, moved.gates, strict=True):
        if hasattr(before.options, "seed"):
            assert after.options.seed == before.options.seed + 2 * efficacy.RESEED_STRIDE
    slow = efficacy.slow_inference_options(inputs)
    dd = inputs.ladder.gate("delay_drop").options
    assert slow[DelayDropOptions]["latency_steps"] == [
        x + 3 for x in dd.latency_steps
    ]  # deadline H_e = 2, + 1
    assert set(slow) == {
        SequenceReplayOptions,
        DelayDropOptions,
        ShadowOptions,
    }  # the gates that inject latency
    slowed = inputs.ladder.with_options(slow)
    assert slowed.gate("delay_drop").options.latency_steps == slow[DelayDropOptions]["latency_steps"]
    assert slowed.gate("simulation").options == inputs.ladder.gate("simulation").options
    with pytest.raises(ConfigError, match="DelayDropOptions has no option 'latency'"):
        inputs.ladder.with_options({DelayDropOptions: {"latency": [9]}})
    assert Path(inputs.gate_file).is_file()


def test_change_bounds_count_only_when_the_arms_ran_against_the_clean_checkpoint():
    from ilgate.gates.config import parse_gate_text

    ladder = parse_gate_text('[ladder]\nname = "t"\n[[gate]]\nname = "offline"\n'
                             '  [[gate.threshold]]\n  metric = "action_l1"\n  upper = 0.1\n'
                             '  [[gate.threshold]]\n  metric = "action_l1"\n  direction = "lower_is_better"\n'
                             '  relative = 0.1\n')
    arm = efficacy.Arm(
        name="permuted_actions",
        what="",
        statuses={"offline": "fail"},
        wall_s=0.0,
        catches=(efficacy.Catch("offline", "action_l1 <= 0.1", 0.2),),
        family="permuted_actions",
        owner="offline",
    )
    alone = efficacy.coverage(ladder, [arm])
    assert [(c["hit_by"], c["evaluated"]) for c in alone] == [(["permuted_actions"], True), ([], False)]
    paired = efficacy.coverage(ladder, [arm], paired=True)
    assert [c["evaluated"] for c in paired] == [True, True]
    clean = efficacy.Arm(name="clean", what="", statuses={"offline": "pass"}, catches=(), wall_s=0.0)
    out = efficacy.Outcome(
        efficacy_id="eff-0",
        checkpoint_id="ckpt-0",
        clean=clean,
        arms=(arm,),
        coverage=paired,
        graded={},
        false_reject=None,
        wall_s={},
    )
    assert out.targets["thresholds_hit_by_nothing"] == ["offline: (action_l1 - baseline) / |baseline| <= 0.1"]
    assert not out.targets["met"]


def test_a_failed_change_bound_is_shown_by_its_paired_bound_not_the_candidates_value():
    from ilgate.efficacy.table import table_rows
    from ilgate.verdicts import GateResult, GateStatus, Threshold, ThresholdResult, Verdict

    rel = Threshold(metric="action_l1", direction="lower_is_better", relative=0.1)
    gain = Threshold(metric="success_rate", direction="higher_is_better", absolute=-0.05)
    value = Threshold(metric="action_l1", upper=0.1)
    results = (
        # The candidate's 0.039 reads as a pass against "<= 0.1"; the paired bound (+25 % worse) fails.
        ThresholdResult(
            threshold=rel,
            kind="change",
            bound=rel.describe(),
            value=0.039,
            baseline=0.031,
            gain=-0.008,
            gain_lower=-0.012,
            relative_gain=-0.26,
            relative_gain_lower=-0.25,
            relative_required=-0.1,
            verdict=Verdict.FAIL,
        ),
        ThresholdResult(
            threshold=gain,
            kind="change",
            bound=gain.describe(),
            value=0.84,
            baseline=0.95,
            gain=-0.11,
            gain_lower=-0.21,
            required=-0.05,
            verdict=Verdict.FAIL,
        ),
        ThresholdResult(
            threshold=value, kind="value", bound=value.describe(), value=0.2, verdict=Verdict.FAIL
        ),
    )
    r = GateResult(
        gate="offline",
        owner="dataset/processors",
        status=GateStatus.FAIL,
        metrics={},
        thresholds=results,
        reason="",
    )
    got = [(c.threshold, c.value, c.judged_on) for c in efficacy.catches_of((r,))]
    assert got == [(rel.describe(), 0.25, efficacy.PAIRED), (gain.describe(), -0.21, efficacy.PAIRED),
                   (value.describe(), 0.2, "value")]
    arm = efficacy.Arm(name="obs_noise.s0.1", what="", statuses={"offline": "fail"}, wall_s=0.0,
                       catches=efficacy.catches_of((r,)), family="obs_noise", owner="offline")
    row = table_rows({"perturbations": [arm.record()]})[0]
    assert row[3:] == [rel.describe(), "0.25 (paired 95 % bound)"]
