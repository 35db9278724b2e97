"""The simulation gate against a scripted fake environment: matched seeds, held-out epoch bias,
per-bin success with Wilson intervals, safety-event counts. (The real simulator runs in
tests/gates/test_end_to_end.py.)"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from ilgate import noninferiority, sequential
from ilgate.errors import ConfigError
from ilgate.gates.base import GateConfig, RunContext
from ilgate.gates.simulation import SimulationGate, SimulationOptions, held_out_epochs
from ilgate.sim import tasks
from ilgate.statistics import exact_interval, wilson
from ilgate.verdicts import Threshold

from .fakes import FakePolicy, fake_manifest


def test_wilson_interval():
    assert wilson(0, 0) == (0.0, 1.0)
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=1e-4)
    lo, hi = wilson(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))


@dataclass
class Step:
    obs: dict
    sent_action: np.ndarray
    projection_active: bool
    contact_force: float
    success: bool
    done: bool


class FakeEnv:
    """Succeeds after 3 steps when the policy pushes +x, else times out at the horizon. Seeds
    below 1000003 land in bin x0y0, the rest in x1y1. Step 2 always touches hard (250 N)."""

    def __init__(self, task, seed, scene="default", horizon=None, controller=None):
        self.task_card = tasks.get_task(task).task_card()
        self.horizon = horizon or 6
        self.log: list[tuple[int, float]] = []

    def _obs(self):
        # Sized by the task card's layout, as the real features are.
        return {k: np.zeros(len(self.task_card.observation_layout[k]), np.float32)
                for k in ("observation.state", "observation.environment_state")}

    def reset(self, seed=None):
        self.seed, self.t = seed, 0
        self.init_bin = "x0y0" if seed < 1_000_003 else "x1y1"
        return self._obs()

    def step(self, action):
        self.t += 1
        self.log.append((self.seed, float(action[0])))
        ok = action[0] > 0 and self.t >= 3
        return Step(
            obs=self._obs(),
            sent_action=np.asarray(action),
            projection_active=abs(action[1]) > 0.5,
            contact_force=250.0 if self.t == 2 else 10.0,
            success=ok,
            done=ok or self.t >= self.horizon,
        )

    def close(self):
        pass

    def command_in_force(self):
        return np.array([0, 0, 0, 0, 0, 0, -1.0])  # OSC_POSE: zero motion, gripper open

    # The true state the task's phase tracker reads: the gripper open and far from the cube,
    # so every tick is in the first phase.
    def eef_pos(self):
        return np.array([0.5, 0.5, 1.2])

    def object_pos(self):
        return np.zeros(3)

    def gripper_width(self):
        return 0.08


@pytest.fixture
def fake_env(monkeypatch):
    envs = []

    def make(task, seed, scene="default", horizon=None, controller=None):
        envs.append(FakeEnv(task, seed, scene, horizon, controller))
        return envs[-1]

    monkeypatch.setattr("ilgate.sim.envs.make_env", make)
    return envs


def release():
    card = tasks.get_task("lift").task_card()
    episodes = [SimpleNamespace(episode_index=i, seed=s, groups={"calibration_epoch": "cal0"}) for i, s in
                enumerate((1_000_001,))]
    return SimpleNamespace(release_id="rel-s", task_card=card, episodes=episodes,
                           schema_={card.action_key: SimpleNamespace(shape=[7])},
                           splits=SimpleNamespace(held_out={"test": {"calibration_epoch": ["cal2"]}}),
                           split_episodes=lambda s: [0])


def ctx_for(cand, base, seeds, tmp_path, thresholds=()):
    cfg = GateConfig(name="simulation", owner="coverage/model", thresholds=tuple(thresholds),
                     # No train frames in this fake release: the executor's state check is off.
                     options=SimulationOptions(episodes=len(seeds), horizon=6, state_threshold=None))
    return RunContext(workspace=None, candidate=cand, baseline=base, release=release(), release_path=tmp_path,
                      processor=None, config=cfg, seeds=tuple(seeds), episodes=len(seeds),
                      artifacts_dir=tmp_path / "r/artifacts/simulation", report_dir=tmp_path / "r")


def test_matched_arms_bins_and_safety_events(fake_env, tmp_path):
    seen = []

    def pushes(sign, lateral=0.0):
        def fn(history):
            seen.append(history[-1]["observation.state"][:3].copy())
            return np.array([[sign, lateral, 0, 0, 0, 0, -1.0]])
        return fn

    cand = FakePolicy(fake_manifest("c", stage="bc"), fn=pushes(+1.0, lateral=0.9))
    # The baseline succeeds only on the second bin's seeds: a matched, paired comparison.
    base = FakePolicy(fake_manifest("b"), fn=lambda h: np.array([[-1.0, 0, 0, 0, 0, 0, -1.0]]))
    seeds = [1_000_000, 1_000_002, 1_000_003, 1_000_004]
    # Four pairs show only a coarse margin: even 4 candidate-only seeds of 4 leave "no worse than -5
    # points" unshown (exact p 0.051), so the change bound asks for -0.5 here.
    run = SimulationGate().measure(ctx_for(cand, base, seeds, tmp_path, [
        Threshold(metric="success_rate", lower=0.5),
        Threshold(metric="success_rate", direction="higher_is_better", absolute=-0.5)]))
    result = run.result
    # the ladder pairs these across rungs: the candidate's episodes in seed order, typed
    assert [e.seed for e in run.summary.episodes] == seeds and run.summary.successes == [True] * 4
    env = fake_env[0]
    assert [s for s, _ in env.log[:3]] == [1_000_000] * 3
    cand_seeds = [s for s, a in env.log if a > 0]
    base_seeds = [s for s, a in env.log if a < 0]
    assert sorted(set(cand_seeds)) == sorted(set(base_seeds)) == seeds  # same seeds for both arms
    # the held-out epoch cal2's eef bias is what the policy saw
    assert np.allclose(seen[0], tasks.CALIBRATION["cal2"]["eef"])
    m, b = result.metrics, result.baseline_metrics
    assert m["success_rate"] == 1.0 and b["success_rate"] == 0.0
    assert m["episodes.bin.x0y0"] == 2 and m["episodes.bin.x1y1"] == 2 and m["episodes.bin.x0y1"] == 0
    assert m["success_rate.bin.x0y1"] is None  # a bin without rollouts has no rate
    assert m["success_rate.bin.x0y0.ci_low"] == pytest.approx(exact_interval(2, 2)[0])  # sqrt(0.025)
    assert m["episode_length_mean"] == 3 and b["episode_length_mean"] == 6
    assert m["contact_force_events"] == 4 and m["contact_force_episodes"] == 4
    assert m["projection_activations"] == 12 and m["projection_rate"] == 1.0
    assert b["projection_activations"] == 0
    assert m["paired.candidate_only"] == 4 and m["paired.baseline_only"] == 0
    assert result.status == "pass"
    narrow = next(t for t in result.thresholds if t.kind == "change")
    assert narrow.p_value < 0.05 and "exact unconditional non-inferiority" in narrow.test
    assert noninferiority.p_value(4, 0, 4, -0.05) == pytest.approx(0.475 ** 4, abs=1e-3)
    assert result.details["epochs"] == ["cal2"] and result.details["seeds"] == seeds
    assert result.details["design"] == {"kind": "fixed", "episodes": 4}
    assert result.details["bins"]["x0y0"]["baseline"]["rate"] == 0.0
    assert result.artifacts[0].path == "artifacts/simulation/episodes.json"
    assert result.evidence["bc_failure"].startswith("0/4 held-out rollouts failed")
    # both arms touch hard at step 2; only the candidate's lateral push trips the projection
    assert (
        result.evidence["no_new_safety_classes"] == "open: new safety-event classes vs baseline: projection"
    )


def test_failing_threshold_and_no_baseline(fake_env, tmp_path):
    cand = FakePolicy(fake_manifest("c", stage="act"), fn=lambda h: np.array([[-1.0, 0, 0, 0, 0, 0, -1.0]]))
    result = SimulationGate().measure(ctx_for(cand, None, [1_000_000, 1_000_003], tmp_path, [
        Threshold(metric="success_rate", lower=0.5),
        Threshold(metric="success_rate", direction="higher_is_better", absolute=-0.05)])).result
    assert result.status == "fail" and result.baseline_metrics is None
    assert [t.verdict for t in result.thresholds] == ["fail", "not_evaluated"]
    assert result.evidence["bc_failure"] == "not applicable: candidate stage act"
    assert result.evidence["act_gain_separated"].startswith("open:")


def test_held_out_epochs_fall_back_to_test_episodes():
    rel = release()
    assert held_out_epochs(rel) == ["cal2"]
    rel.splits = SimpleNamespace(held_out={})
    assert held_out_epochs(rel) == ["cal0"]


def test_task_without_simulator_is_skipped(tmp_path):
    cand = FakePolicy(fake_manifest("c"))
    ctx = ctx_for(cand, None, [1], tmp_path)
    ctx.release.task_card = ctx.release.task_card.model_copy(update={"task": "push", "env_name": None})
    run = SimulationGate().measure(ctx)
    assert run.result.status == "skipped" and "has no simulator" in run.result.reason
    assert run.summary is None  # the ladder then pairs nothing for this rung


# ---- the sequential design ---------------------------------------------------------------------
def sequential_ctx(cand, base, n, tmp_path, thresholds, batch=5):
    cfg = GateConfig(name="simulation", owner="coverage/model", thresholds=tuple(thresholds),
                     options=SimulationOptions(episodes=n, horizon=6, state_threshold=None, sequential=True,
                                               batch=batch))
    seeds = tuple(range(1_000_000, 1_000_000 + n))
    return RunContext(workspace=None, candidate=cand, baseline=base, release=release(), release_path=tmp_path,
                      processor=None, config=cfg, seeds=seeds, episodes=n,
                      artifacts_dir=tmp_path / "r/artifacts/simulation", report_dir=tmp_path / "r")


WINS = lambda h: np.array([[1.0, 0, 0, 0, 0, 0, -1.0]])  # noqa: E731  (succeeds at step 3)
LOSES = lambda h: np.array([[-1.0, 0, 0, 0, 0, 0, -1.0]])  # noqa: E731
BAR = Threshold(metric="success_rate.ci_low", lower=0.5)


def test_sequential_stops_once_the_bound_is_shown(fake_env, tmp_path):
    # Every rollout succeeds: the anytime-valid lower bound clears 0.5 after 9 successes in a row
    # (alpha 2.5 %), so the gate stops at the second look (10 episodes) of at most 40.
    cand = FakePolicy(fake_manifest("c", stage="chunked"), fn=WINS)
    result = SimulationGate().measure(sequential_ctx(cand, None, 40, tmp_path, [BAR])).result
    design = result.details["design"]
    assert design["kind"] == "sequential" and design["episodes"] == 10 and design["max_episodes"] == 40
    assert design["saved"] == pytest.approx(0.75)
    assert [look["episodes"] for look in design["looks"]] == [5, 10]
    assert result.metrics["episodes"] == 10 and result.metrics["episodes_planned"] == 40
    assert result.metrics["success_rate.ci_low"] == pytest.approx(sequential.success_sequence([True] * 10,
                                                                                              0.025)[0])
    assert result.status == "pass" and result.details["seeds"] == list(range(1_000_000, 1_000_010))
    title, header, rows = SimulationGate().tables(result.model_dump(mode="json"))[0]
    assert title == ("Simulation, sequential: 10 of at most 40 episodes per arm (75% saved against the "
                     "fixed design)")
    assert header == ["episodes", "success_rate.ci_low >= 0.5"] and rows == [["5", "open"], ["10", "pass"]]


def test_sequential_stops_early_to_reject_too(fake_env, tmp_path):
    cand = FakePolicy(fake_manifest("c", stage="chunked"), fn=LOSES)
    result = SimulationGate().measure(sequential_ctx(cand, None, 40, tmp_path, [BAR])).result
    assert result.details["design"]["episodes"] == 10 and result.status == "fail"
    assert result.details["design"]["looks"][-1]["decided"] == {"success_rate.ci_low >= 0.5": "fail"}


def test_a_sequential_change_bound_is_an_anytime_valid_test(fake_env, tmp_path):
    cand = FakePolicy(fake_manifest("c", stage="chunked"), fn=WINS)
    base = FakePolicy(fake_manifest("b"), fn=WINS)
    result = SimulationGate().measure(sequential_ctx(cand, base, 60, tmp_path, [
        Threshold(metric="success_rate.ci_low", lower=0.5),
        Threshold(metric="success_rate", direction="higher_is_better", absolute=-0.15)], batch=10)).result
    change = next(t for t in result.thresholds if t.kind == "change")
    assert result.paired["success_rate"].design == "sequential"
    assert "anytime-valid test by betting" in change.test and change.verdict == "pass"
    # both arms win every seed: the wealth grows by (1 + 0.75 * 0.15 / 0.85)... per pair until it
    # reaches 1 / alpha = 20, so the gate stops once both bounds are shown
    used = result.details["design"]["episodes"]
    assert used < 60 and change.pairs == used and change.p_value <= 0.05


def test_sequential_refuses_a_maximum_that_cannot_decide(fake_env, tmp_path):
    cand = FakePolicy(fake_manifest("c", stage="chunked"), fn=WINS)
    with pytest.raises(ConfigError, match="even 9 successes in a row are needed"):
        SimulationGate().measure(sequential_ctx(cand, None, 8, tmp_path,
                                                [Threshold(metric="success_rate.ci_low", lower=0.5)]))
    assert fake_env == []  # nothing rolled out
