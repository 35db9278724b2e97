"""shadow: the baseline drives robosuite, the tiny candidate only proposes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ilgate.errors import ConfigError
from ilgate.gates import GATES
from ilgate.gates.logged_shadow import flag_runs
from ilgate.gates.shadow import OodScorer
from ilgate.gates.timing import held_out
from ilgate.verdicts import GateStatus

from .timing_world import context, world

pytestmark = pytest.mark.sim
GATE = GATES["shadow"]
OPTS = "episodes = 1\nhorizon = 30"


@pytest.fixture(scope="module")
def expert_driven():
    ctx = context("shadow", OPTS)
    run = GATE.measure(ctx)
    return ctx, run.result, run.summary


def test_expert_drives_and_the_four_actions_stay_apart(expert_driven):
    ctx, r, _ = expert_driven
    assert r.status == GateStatus.PASS and r.owner == "policy/data"
    assert r.details["driver"] == "expert"
    assert r.details["operator"] == held_out(world().release, "test", "operator")  # the test split's operator
    art = json.loads((ctx.report_dir / r.artifacts[0].path).read_text())
    ep = art["episodes"][0]
    n = len(ep["proposal"])
    assert n == r.metrics["ticks"] == 30
    assert all(len(ep[k]) == n for k in ("projected", "sent", "baseline", "candidate_source", "divergence"))
    proposal, projected = np.asarray(ep["proposal"]), np.asarray(ep["projected"])
    sent, baseline = np.asarray(ep["sent"]), np.asarray(ep["baseline"])
    assert np.all(np.abs(projected) <= 1.0 + 1e-6)  # the projection's per-step limits hold
    assert not np.allclose(proposal, baseline)  # the candidate did not drive
    # The controller got the baseline's action after projection, never the candidate's.
    assert np.abs(sent - np.clip(baseline, -1.0, 1.0)).max() < 0.61
    assert np.abs(sent - baseline).max() < np.abs(sent - proposal).max()


def test_metrics_and_evidence(expert_driven):
    _, r, summary = expert_driven
    m = r.metrics
    for key in (
        "divergence_p50",
        "divergence_p95",
        "divergence_max",
        "projection_delta_mean",
        "projection_rate",
        "ood_score_p50",
        "ood_score_p95",
        "ood_score_max",
        "ood_rate",
        "intervention_requests",
        "new_safety_event_classes",
        "candidate_underrun_rate",
        "baseline_success_rate",
    ):
        assert m[key] is not None, key
    assert m["invariant_violations"] == 0
    classes = r.details["safety_classes"]
    assert classes["new"] == sorted(set(classes["candidate"]) - set(classes["baseline"]))
    assert m["new_safety_event_classes"] == len(classes["new"])
    assert set(classes["demonstrations"]) | set(classes["baseline_run"]) == set(classes["baseline"])
    assert "new safety-event classes" in r.evidence["no_new_safety_classes"]
    assert "intervention request" in r.evidence["reported_together"]
    # what the hardware card reads of it, typed
    assert summary.ood_threshold == r.details["thresholds"]["ood"] and summary.request_ticks == 3
    assert (
        summary.ood_score_p95 == m["ood_score_p95"]
        and summary.contact_force_p99 == r.details["contact_force_p99"]
    )


def test_a_checkpoint_baseline_drives_when_given():
    w = world()
    r = GATE.measure(context("shadow", OPTS, candidate=w.chunked, baseline=w.bc)).result
    assert (
        r.details["driver"] == "checkpoint"
        and r.details["baseline_checkpoint"] == w.bc.manifest.checkpoint_id
    )
    with pytest.raises(ConfigError, match="needs --baseline"):
        GATE.measure(context("shadow", OPTS + '\nbaseline = "checkpoint"'))


def test_tight_thresholds_raise_intervention_requests():
    r = GATE.measure(context("shadow", OPTS + "\ndivergence_threshold = 0.01\nrequest_ticks = 2",
                         '[[gate.threshold]]\nmetric = "intervention_requests"\nupper = 0')).result
    assert r.metrics["intervention_requests"] >= 1 and r.status == GateStatus.FAIL


def test_ood_scorer_and_request_runs():
    rng = np.random.default_rng(0)
    train = rng.standard_normal((200, 3))
    scorer = OodScorer(train, np.repeat(np.arange(4), 50), np.zeros(3), np.ones(3), None, limit=1000)
    assert scorer.score(train[:5]).max() == 0.0  # a train frame is its own nearest neighbour
    assert scorer.score(np.full((1, 3), 10.0))[0] > 5.0
    assert flag_runs([True, True, False, True, True, True, False, True], 2) == [(0, 2), (3, 6)]
