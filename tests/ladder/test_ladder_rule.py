"""The ladder's promotion rule: a rung rejected by its own gates is never a baseline; the first
rung that passes its own gates is a first approval (value bounds only; every rung's own run
judged at alpha / the rungs offered one); a higher rung is promoted only for an independent gain over the
previous *approved* rung (the lower bound of its paired gain above zero: Welch t over training
seeds, or over episodes with one seed) and a matched gate run that promotes it. A ladder that
promotes nothing ends in a verdict naming the best rung and the bound it missed.

Training and gate runs are replaced by recorded outcomes here (this is a unit test of the
rule); tests/ladder/test_ladder_real.py runs the real thing at tiny size.
"""

from __future__ import annotations

import dataclasses
import json
import re
from types import SimpleNamespace

import pytest

import ilgate.ladder as ladder
from ilgate.gates.runner import RunOutcome
from ilgate.gates.simulation import EpisodeOutcome, SimulationSummary
from ilgate.ladder import FIRST_APPROVAL, paired_gain, run_ladder
from ilgate.ladder.gain import pairwise
from ilgate.statistics import mcnemar_exact
from ilgate.verdicts import GateResult, GateStatus, Threshold, evaluate
from ilgate.workspace import init_workspace

EPISODES = 40
# RunOutcome's flag for "promoted with no baseline" (whatever the decision calls it).
NO_STAMP = {
    f.name: False for f in dataclasses.fields(RunOutcome) if f.name in ("rubber_stamp", "first_approval")
}


def test_clear_gain_has_a_positive_lower_bound():
    base = [[i % 2 == 0 for i in range(EPISODES)]] * 2  # 50 %
    cand = [[i % 10 != 0 for i in range(EPISODES)]] * 2  # 90 %
    g = paired_gain(cand, base)
    assert g.gain == pytest.approx(0.4)
    assert 0 < g.ci_low < 0.4 < g.ci_high
    assert (g.seeds, g.baseline_seeds, g.seeds_left_out, g.episodes) == (2, 2, 0, EPISODES)
    assert g.p_value is None  # McNemar needs one seed per rung
    # the seeds of each rung agree exactly, so Welch has no width to give: the episodes' paired t
    assert g.method == "paired-t-episodes" and g.df == EPISODES - 1


def test_no_gain_straddles_zero_and_is_deterministic():
    a = [[i % 2 == 0 for i in range(EPISODES)]]
    b = [[i % 2 == 1 for i in range(EPISODES)]]
    g = paired_gain(a, b)
    assert g.gain == 0 and g.ci_low < 0 < g.ci_high
    assert paired_gain(a, b) == g
    assert g.p_value == pytest.approx(mcnemar_exact(a[0], b[0]))  # 20 vs 20 discordant: p > 0.5


def test_a_seed_without_outcomes_is_left_out_not_a_crash():
    # The crash: one candidate seed stopped before the simulation gate.
    g = paired_gain([[1] * 10, []], [[0] * 10])
    assert g.gain == 1.0 and g.seeds == 1 and g.seeds_left_out == 1 and g.method == "mcnemar-exact"
    assert g.p_value == 2.0 ** -10 and 0 < g.ci_low < 1.0 == g.ci_high  # 10 of 10 discordant pairs
    # unequal outcomes across seeds: two full seeds at 80 % and 40 %, one empty, against 50 %
    cand = [[i % 5 != 0 for i in range(10)], [i % 5 < 2 for i in range(10)], []]
    base = [[i % 2 == 0 for i in range(10)], [i % 2 == 1 for i in range(10)]]
    g = paired_gain(cand, base)
    assert (
        g.gain == pytest.approx(0.6 - 0.5)
        and g.seeds == 2
        and g.baseline_seeds == 2
        and g.seeds_left_out == 1
    )
    assert g.ci_low < g.gain < g.ci_high and g.method == "welch-seeds" and g.df == pytest.approx(1.0)
    # nothing to pair with: None, not a crash
    assert paired_gain([[]], [[True]]) is None and paired_gain([[True]], [[], []]) is None


def test_pairwise_covers_every_lower_rung():
    rows = pairwise(("bc", "chunked", "act"), {"bc": [[False] * 4], "chunked": [[True] * 4], "act": [[]]})
    assert [(r.stage, r.over) for r in rows] == [("chunked", "bc"), ("act", "bc"), ("act", "chunked")]
    assert rows[0].gain.gain == 1.0 and rows[1].gain is None


# ---- the walk over rungs, with recorded outcomes -------------------------------------------------
FACTS = {"bc": dict(n_obs_steps=1, chunk_size=1, n_action_steps=1, policy_config={"use_vae": False}),
         "chunked": dict(n_obs_steps=1, chunk_size=10, n_action_steps=5, policy_config={"use_vae": False}),
         "act": dict(n_obs_steps=1, chunk_size=10, n_action_steps=5, policy_config={"use_vae": True})}


class _Recorded:
    """Stands in for train() and run_gates(); writes real decision files for the ladder and hands
    it the simulation gate's episodes typed, as the runner does.

    success: stage -> [per training seed: success rate, or None when its run stopped before
    simulation (offline failed)]. own_fail: stages whose gates fail on a value bound."""

    def __init__(self, ws, success, own_fail=()):
        self.ws, self.success, self.own_fail, self.matched = ws, success, set(own_fail), []
        self.rungs_offered: list[int] = []  # what each own (no-baseline) run shared the level among

    def train(self, ws, stage, release_id, processor_id, cfg, seed, progress):
        # seed 0 is representative
        curves = SimpleNamespace(val=SimpleNamespace(values={"loss": [1.0 + seed]}))
        return SimpleNamespace(
            checkpoint_id=f"ckpt-{stage}-{seed}",
            stage=stage,
            curves=curves,
            release_id="rel-x",
            processor_id="proc-x",
            train_config={"steps": 10, "batch_size": 4},
            aggregation="none",
            aggregation_weight=None,
            controller_rate_hz=20.0,
            **FACTS[stage],
        )

    def load_inputs(self, ws, checkpoint, baseline=None, gate_file=None):
        return SimpleNamespace(checkpoint=checkpoint, baseline=baseline)

    def run_gates(self, inputs, episodes=None, keep_going=False, progress=None, record=True, signing_key=None,
                  parallel=None, reuse=False, rungs=1):
        _, stage, seed = inputs.checkpoint.split("-")
        if inputs.baseline:
            self.matched.append((inputs.checkpoint, inputs.baseline))
        else:
            self.rungs_offered.append(rungs)
        rate = self.success[stage][int(seed)]
        out = self.ws.reports / f"run-{inputs.checkpoint}-{inputs.baseline}"
        out.mkdir(parents=True, exist_ok=True)
        fails = stage in self.own_fail or rate is None
        (out / "decision.json").write_text(json.dumps({"decision": "reject" if fails else "promote",
                                                       "blocking": ["recorded"] if fails else []}))
        bound = Threshold(metric="success_rate.ci_low", lower=0.5)
        results, summaries = [], {}
        if rate is None:  # stopped at offline: simulation never ran
            t = evaluate(Threshold(metric="action_l1", upper=0.35), 0.9, None, has_baseline=False)
            results = [
                GateResult(
                    gate="offline",
                    owner="o",
                    status=GateStatus.FAIL,
                    reason=t.reason,
                    metrics={"action_l1": 0.9},
                    thresholds=[t],
                ),
                GateResult(gate="simulation", owner="o", status=GateStatus.SKIPPED, reason="offline failed"),
            ]
        else:
            rows = [i < rate * EPISODES for i in range(EPISODES)]
            low = 0.3 if stage in self.own_fail else 0.6
            t = evaluate(bound, low, None, has_baseline=False)
            results = [
                GateResult(
                    gate="simulation",
                    owner="o",
                    status=GateStatus.PASS if t.verdict == "pass" else GateStatus.FAIL,
                    reason=t.reason,
                    metrics={"success_rate": rate, "success_rate.ci_low": low},
                    thresholds=[t],
                )
            ]
            episodes_ = tuple(
                EpisodeOutcome(seed=i, init_bin=f"b{i % 2}", success=r) for i, r in enumerate(rows)
            )
            summaries = {"simulation": SimulationSummary(episodes=episodes_)}
        return RunOutcome(
            run_id=out.name,
            decision="reject" if fails else "promote",
            **NO_STAMP,
            report_dir=out,
            report_path=out / "report.json",
            decision_path=out / "decision.json",
            results=tuple(results),
            summaries=summaries,
        )


@pytest.fixture
def recorded(tmp_path, monkeypatch):
    ws = init_workspace(tmp_path)
    appended = []
    monkeypatch.setattr(ladder, "record_promotion", lambda ledger, d, file, p, key: appended.append(p))
    monkeypatch.setattr(
        "ilgate.decision.Decision.model_validate_json", staticmethod(lambda text: json.loads(text))
    )
    # the evidence that loads real checkpoints is tested with real ones (test_ladder_real.py)
    monkeypatch.setattr(ladder, "measure_modes", lambda ws, reps, gate_file=None: (None, "recorded"))
    monkeypatch.setattr(ladder, "measure_ablation", lambda ws, reps, gate_file, episodes: (None, "recorded"))

    def make(success, own_fail=()):
        rec = _Recorded(ws, success, own_fail)
        monkeypatch.setattr(ladder, "train", rec.train)
        monkeypatch.setattr(ladder, "load_inputs", rec.load_inputs)
        monkeypatch.setattr(ladder, "run_gates", rec.run_gates)
        rec.appended = appended
        return rec
    return ws, make


def _report(ws, out):
    return json.loads((ws.reports / out.ladder_id / "ladder.json").read_text())


def test_promotes_a_rung_that_beats_its_predecessor_and_holds_one_that_does_not(recorded):
    ws, make = recorded
    rec = make({"bc": [0.5, 0.5], "chunked": [0.9, 0.9], "act": [0.9, 0.9]})  # act is no better than chunked
    out = run_ladder(ws, "rel-x", "proc-x", stages=("bc", "chunked", "act"), seeds=2)

    rungs = {r.stage: r for r in out.rungs}
    assert rungs["bc"].promoted and rungs["bc"].reason == FIRST_APPROVAL
    assert rungs["chunked"].promoted and rungs["chunked"].reason.startswith("gain over bc +0.400")
    assert not rungs["act"].promoted
    assert rungs["act"].reason.startswith("no independent gain over chunked")
    assert out.approved_stage == "chunked" and out.approved_checkpoint == "ckpt-chunked-0"
    assert (
        out.decision == "promote"
        and out.decision_path == "reports/run-ckpt-chunked-0-ckpt-bc-0/decision.json"
    )
    assert out.verdict.startswith("promote: chunked (ckpt-chunked-0): gain over bc +0.400")
    # the promoted rung is re-gated against the approved one as its baseline (a matched arm)
    assert rec.matched == [("ckpt-chunked-0", "ckpt-bc-0")]
    assert len(rec.appended) == 1  # bc's first approval; chunked's matched run records itself
    report = _report(ws, out)
    assert report["rungs"][1]["gain"]["ci_low"] > 0 >= report["rungs"][2]["gain"]["ci_low"]
    # the first approved rung has no gain (nothing below it); only a matched run leaves its decision
    assert report["rungs"][0]["gain"] is None and "matched_decision" not in report["rungs"][0]
    assert report["rungs"][1]["matched_decision"].endswith("run-ckpt-chunked-0-ckpt-bc-0/decision.json")
    assert "matched_decision" not in report["rungs"][2]
    assert (ws.reports / out.ladder_id / "ladder.png").stat().st_size > 1000
    # every rung against every lower rung, for information
    assert [(p["stage"], p["over"]) for p in report["pairwise"]] == [("chunked", "bc"), ("act", "bc"),
                                                                   ("act", "chunked")]
    assert report["pairwise"][1]["gain"]["gain"] == pytest.approx(0.4)
    # the table shows the metric each gate declares for it, in the registry's order
    md = (ws.reports / out.ladder_id / "ladder.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| rung | own gates |"))
    assert header.startswith(
        "| rung | own gates | promoted | offline.action_l1 | sequence_replay.jerk.boundary | "
        "simulation.success_rate |"
    )
    assert "## Paired differences (for information)" in md and "| act | +0.400" in md
    assert "Student-t 95 % intervals" in md


def test_a_rung_rejected_by_its_own_gates_is_never_a_baseline(recorded):
    # bc fails a value bound of its own gates: chunked is the first approval (its own run judged at
    # alpha / 3, the level shared among the 3 rungs offered one), and act is compared with chunked.
    ws, make = recorded
    rec = make({"bc": [0.3], "chunked": [0.6], "act": [0.95]}, own_fail=("bc",))
    out = run_ladder(ws, "rel-x", "proc-x", stages=("bc", "chunked", "act"), seeds=1)
    rungs = {r.stage: r for r in out.rungs}
    assert not rungs["bc"].promoted and rungs["bc"].reason.startswith(
        "rejected by its own gates (simulation: success_rate.ci_low >= 0.5 (0.3)); never a baseline")
    assert rungs["chunked"].promoted and rungs["chunked"].reason == FIRST_APPROVAL
    assert rungs["act"].promoted and rungs["act"].reason.startswith("gain over chunked")
    assert rec.matched == [("ckpt-act-0", "ckpt-chunked-0")]
    assert set(rec.rungs_offered) == {3}  # every own run shared the level among the 3 rungs
    report = _report(ws, out)
    assert report["format"] == "ilgate.ladder/3" and report["first_approval_share"] == 3
    assert report["rule"]["first_approval"].startswith(
        "first approval is offered to each rung in turn, lowest first, each rung's own run judged at "
        "alpha / 3 (3 rungs)")
    md = (ws.reports / out.ladder_id / "ladder.md").read_text()
    assert f"The rule: {report['rule']['first_approval']}. The gain rule: {report['rule']['gain']}." in md
    # one seed per rung: the pairwise rows carry the exact McNemar p, and name their method
    act_bc = next(p for p in report["pairwise"] if (p["stage"], p["over"]) == ("act", "bc"))
    assert act_bc["gain"]["p_value"] == pytest.approx(mcnemar_exact([i < 38 for i in range(40)],
                                                                   [i < 12 for i in range(40)]))
    assert act_bc["gain"]["method"] == "mcnemar-exact" and "exact McNemar p=" in md


def test_multi_seed_run_with_a_seed_stopped_before_simulation(recorded):
    # The issue's `ladder run --seeds 2` crash: chunked's seed 1 failed offline, so it has no
    # simulation outcomes; its seed 0 is the representative and passes.
    ws, make = recorded
    make({"bc": [0.4, 0.5], "chunked": [0.9, None]})
    out = run_ladder(ws, "rel-x", "proc-x", stages=("bc", "chunked"), seeds=2)
    report = _report(ws, out)
    gain = report["rungs"][1]["gain"]
    assert gain["seeds"] == 1 and gain["baseline_seeds"] == 2 and gain["seeds_left_out"] == 1
    assert gain["method"] == "paired-t-episodes"  # one candidate seed: no between-seed variance
    assert gain["gain"] == pytest.approx(0.9 - 0.45)
    assert out.approved_stage == "chunked"
    # seed statistics are Student t over the seeds that report the metric
    m = report["rungs"][0]["metrics"]["simulation.success_rate"]
    assert m["mean"] == pytest.approx(0.45) and m["ci_high"] - m["ci_low"] == pytest.approx(
        2 * 12.706204736 * 0.0707106781 / 2 ** 0.5, rel=1e-6)


def test_nothing_promoted_ends_in_a_verdict_naming_the_best_rung(recorded):
    ws, make = recorded
    make({"bc": [0.2], "chunked": [0.45]}, own_fail=("bc", "chunked"))
    out = run_ladder(ws, "rel-x", "proc-x", stages=("bc", "chunked"), seeds=1)
    assert out.decision == "reject" and out.approved_stage is None
    assert out.verdict == (
        "reject: no rung promoted; best rung chunked (simulation.success_rate 0.450) missed "
        "simulation: success_rate.ci_low >= 0.5 (0.3)"
    )
    assert out.decision_path == "reports/run-ckpt-chunked-0-None/decision.json"  # the best rung's rejection
    assert f"**Verdict:** {out.verdict}" in (ws.reports / out.ladder_id / "ladder.md").read_text()


def test_checklist_rows_are_evaluated_across_the_ladder(recorded):
    ws, make = recorded
    make({"bc": [0.25], "chunked": [0.9], "act": [0.95]})
    out = run_ladder(ws, "rel-x", "proc-x", stages=("bc", "chunked", "act"), seeds=1)
    rows = {c["id"]: c for c in _report(ws, out)["checklist"]}
    bc = rows["bc_failure"]
    assert bc["status"] == "evidence"
    assert bc["evidence"][0].startswith("bc (plain BC) success 0.25 over 1 seed(s); its own gates passed")
    assert bc["evidence"][1] == "30/40 held-out rollouts failed, by initial-state bin: b0 15, b1 15"
    assert bc["evidence"][2] == "mode averaging not measured: recorded"
    assert bc["evidence"][3].startswith("chunked (K = 10, H_e = 5) - bc paired success: +0.650 [")
    assert bc["evidence"][4] == "failure named for chunking to fix: failures concentrated in bin(s) b0, b1"
    act = rows["act_gain_separated"]
    assert act["status"] == "open"  # no ablation in a recorded run
    assert act["evidence"][:3] == ["data: the same release, processor, step budget and batch size",
                                   "encoder: the same network fields (only the cVAE fields differ)",
                                   "chunk length: the same K = 10, H_e = 5"]
    assert (
        act["evidence"][3]
        == "aggregation: both trained with aggregation none; aggregation ablation not run: recorded"
    )
    assert act["evidence"][-1] == "open: no aggregation on/off ablation"


# ---- DAgger rounds as rungs -----------------------------------------------------------------------
def test_a_rung_name_is_a_stage_or_a_stage_after_dagger_rounds():
    from ilgate.errors import UsageError
    from ilgate.ladder import RungSpec, parse_rung

    assert parse_rung("bc") == RungSpec("bc", "bc", 0)
    assert parse_rung("chunked+dagger") == RungSpec("chunked+dagger", "chunked", 1)
    assert parse_rung("act+dagger3") == RungSpec("act+dagger3", "act", 3)
    for bad, message in [
        ("chunked+dart", "rung 'chunked+dart': after '+' expected steer, dagger or daggerR"),
        ("chunked+dagger0", "rung 'chunked+dagger0': after '+' expected steer, dagger or daggerR"),
        ("lstm+dagger", "unknown stage 'lstm' in rung 'lstm+dagger'; known: bc, chunked, act"),
    ]:
        with pytest.raises(UsageError, match=re.escape(message)):
            parse_rung(bad)


def test_a_dagger_rung_is_its_stage_after_dagger_and_is_promoted_by_the_same_rule(recorded, monkeypatch):
    ws, make = recorded
    rec = make({"bc": [0.5, 0.5], "chunked": [0.5, 0.5], "chunked+dagger2": [0.95, 0.95]})
    FACTS.setdefault("chunked+dagger2", FACTS["chunked"])
    trained, dagger_calls, checked = [], [], []
    train = rec.train

    def counting_train(ws_, stage, *args, **kwargs):
        trained.append((stage, kwargs["seed"]))
        return train(ws_, stage, *args, **kwargs)

    def fake_dagger(ws_, checkpoint, opts, gate_file=None, progress=True, gate_progress=None, parallel=None):
        dagger_calls.append((checkpoint, opts.rounds, opts.episodes, opts.gate_episodes))
        seed = checkpoint.rsplit("-", 1)[1]
        rounds = [SimpleNamespace(checkpoint_id=f"r{i}") for i in range(opts.rounds - 1)]
        rounds.append(SimpleNamespace(checkpoint_id=f"ckpt-chunked+dagger2-{seed}"))
        return SimpleNamespace(rounds=rounds, report_path=ws.reports / f"dagger-{seed}" / "dagger.json")

    monkeypatch.setattr(ladder, "train", counting_train)
    monkeypatch.setattr(ladder, "run_dagger", fake_dagger)
    monkeypatch.setattr(
        ladder,
        "read_manifest",
        lambda ws_, cid: train(
            ws_, cid.split("-")[1], "rel-x", "proc-x", {}, seed=int(cid.rsplit("-", 1)[1]), progress=False
        ),
    )
    monkeypatch.setattr(ladder, "load_release", lambda ws_, rid: (rid, None))
    monkeypatch.setattr(ladder, "check_labellable", lambda release: checked.append(release))
    out = run_ladder(ws, "rel-x", "proc-x", stages=("bc", "chunked", "chunked+dagger2"), seeds=2, episodes=40,
                     dagger_episodes=7)

    # chunked is trained once per seed and shared by its DAgger rung, whose rounds start from it
    assert sorted(trained) == [("bc", 0), ("bc", 1), ("chunked", 0), ("chunked", 1)]
    assert dagger_calls == [("ckpt-chunked-0", 2, 7, 40), ("ckpt-chunked-1", 2, 7, 40)]
    assert checked == ["rel-x"]  # the expert is checked for before any training
    rungs = {r.stage: r for r in out.rungs}
    # chunked shows no gain over bc; the DAgger rung's gain over bc (the approved rung) is shown
    # above zero, and the matched run against bc promotes it
    assert not rungs["chunked"].promoted
    assert rungs["chunked+dagger2"].promoted and rungs["chunked+dagger2"].reason.startswith(
        "gain over bc +0.450"
    )
    assert out.approved_checkpoint == "ckpt-chunked+dagger2-0"
    assert rec.matched[-1] == ("ckpt-chunked+dagger2-0", "ckpt-bc-0")
    report = _report(ws, out)
    assert report["rungs"][2]["dagger_reports"] == [
        "reports/dagger-0/dagger.json",
        "reports/dagger-1/dagger.json",
    ]
    assert "dagger_reports" not in report["rungs"][1] and report["dagger_episodes"] == 7


def test_a_ladder_without_dagger_rungs_keeps_its_id_inputs(recorded):
    ws, make = recorded
    make({"bc": [0.5]})
    out = run_ladder(ws, "rel-x", "proc-x", stages=("bc",), seeds=1, dagger_episodes=9)
    assert "dagger_episodes" not in _report(ws, out)
    with pytest.raises(Exception, match="a rung is named twice"):
        run_ladder(ws, "rel-x", "proc-x", stages=("bc", "bc"), seeds=1)
