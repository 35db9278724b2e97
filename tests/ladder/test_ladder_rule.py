"""The ladder's promotion rule: a rung is promoted only for an independent gain over the
previous *approved* rung (the lower bound of the paired-bootstrap gain above zero).

Training and gate runs are replaced by recorded outcomes here (this is a unit test of the
rule); tests/ladder/test_ladder_real.py runs the real thing at tiny size.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

import ilgate.ladder as ladder
from ilgate.gates.runner import RunOutcome
from ilgate.gates.simulation import EpisodeOutcome, SimulationSummary
from ilgate.ladder import paired_gain, run_ladder
from ilgate.workspace import init_workspace

EPISODES = 40


def test_clear_gain_has_a_positive_lower_bound():
    base = [[i % 2 == 0 for i in range(EPISODES)]] * 2  # 50 %
    cand = [[i % 10 != 0 for i in range(EPISODES)]] * 2  # 90 %
    g = paired_gain(cand, base)
    assert g.gain == pytest.approx(0.4)
    assert 0 < g.ci_low < 0.4 < g.ci_high


def test_no_gain_straddles_zero_and_is_deterministic():
    a = [[i % 2 == 0 for i in range(EPISODES)]]
    b = [[i % 2 == 1 for i in range(EPISODES)]]
    g = paired_gain(a, b)
    assert g.gain == 0 and g.ci_low < 0 < g.ci_high
    assert paired_gain(a, b) == g


# ---- the walk over rungs, with recorded outcomes -------------------------------------------------
SUCCESS = {"bc": 0.5, "chunked": 0.9, "act": 0.9}  # act is no better than chunked


class _Recorded:
    """Stands in for train() and run_gates(); writes real decision files for the ladder and hands
    it the simulation gate's episodes typed, as the runner does."""

    def __init__(self, ws):
        self.ws, self.matched = ws, []

    def train(self, ws, stage, release_id, processor_id, cfg, seed, progress):
        curves = SimpleNamespace(val=SimpleNamespace(values={}))
        return SimpleNamespace(checkpoint_id=f"ckpt-{stage}-{seed}", stage=stage, curves=curves)

    def load_inputs(self, ws, checkpoint, baseline=None, gate_file=None):
        return SimpleNamespace(checkpoint=checkpoint, baseline=baseline)

    def run_gates(self, inputs, episodes=None, keep_going=False, progress=None, record=True):
        stage = inputs.checkpoint.split("-")[1]
        if inputs.baseline:
            self.matched.append((inputs.checkpoint, inputs.baseline))
        rate = SUCCESS[stage]
        rows = [i < rate * EPISODES for i in range(EPISODES)]
        out = self.ws.reports / f"run-{inputs.checkpoint}-{inputs.baseline}"
        out.mkdir(parents=True, exist_ok=True)
        (out / "decision.json").write_text(json.dumps({"decision": "promote"}))
        result = SimpleNamespace(gate="simulation", status="pass", metrics={"success_rate": rate})
        episodes = tuple(EpisodeOutcome(seed=i, init_bin="all", success=r) for i, r in enumerate(rows))
        return RunOutcome(run_id=out.name, decision="promote", rubber_stamp=False, report_dir=out,
                          report_path=out / "report.json", decision_path=out / "decision.json",
                          results=(result,), summaries={"simulation": SimulationSummary(episodes=episodes)})


def test_promotes_a_rung_that_beats_its_predecessor_and_holds_one_that_does_not(tmp_path, monkeypatch):
    ws = init_workspace(tmp_path)
    rec = _Recorded(ws)
    monkeypatch.setattr(ladder, "train", rec.train)
    monkeypatch.setattr(ladder, "load_inputs", rec.load_inputs)
    monkeypatch.setattr(ladder, "run_gates", rec.run_gates)
    appended = []
    monkeypatch.setattr("ilgate.ledger.Ledger.append_promotion", lambda self, d, p: appended.append(p))
    monkeypatch.setattr("ilgate.decision.Decision.model_validate_json", staticmethod(lambda text: json.loads(text)))

    out = run_ladder(ws, "rel-x", "proc-x", stages=("bc", "chunked", "act"), seeds=2)

    rungs = {r.stage: r for r in out.rungs}
    assert rungs["bc"].promoted and "no approved rung below it" in rungs["bc"].reason
    assert rungs["chunked"].promoted and rungs["chunked"].reason.startswith("gain over bc +0.400")
    assert not rungs["act"].promoted
    assert rungs["act"].reason.startswith("no independent gain over chunked")
    assert out.approved_stage == "chunked" and out.approved_checkpoint == "ckpt-chunked-0"
    assert out.decision == "promote" and out.decision_path == "reports/run-ckpt-chunked-0-ckpt-bc-0/decision.json"
    # the promoted rung is re-gated against the approved one as its baseline (a matched arm)
    assert rec.matched == [("ckpt-chunked-0", "ckpt-bc-0")]
    assert len(appended) == 1  # bc's rubber stamp; chunked's matched run records itself
    report = json.loads((ws.reports / out.ladder_id / "ladder.json").read_text())
    assert report["rungs"][1]["gain"]["ci_low"] > 0 >= report["rungs"][2]["gain"]["ci_low"]
    # the first approved rung has no gain (nothing below it); only a matched run leaves its decision
    assert report["rungs"][0]["gain"] is None and "matched_decision" not in report["rungs"][0]
    assert report["rungs"][1]["matched_decision"].endswith("run-ckpt-chunked-0-ckpt-bc-0/decision.json")
    assert "matched_decision" not in report["rungs"][2]
    assert (ws.reports / out.ladder_id / "ladder.png").stat().st_size > 1000
    # the table shows the metric each gate declares for it, in the registry's order
    header = next(line for line in (ws.reports / out.ladder_id / "ladder.md").read_text().splitlines()
                  if line.startswith("| rung |"))
    assert header.startswith("| rung | promoted | offline.action_l1 | sequence_replay.jerk.boundary | "
                             "simulation.success_rate |")
