"""The ladder's promotion rule on its own (`judge_rung`): no training, no gate runs, no files.

One row per case the rule distinguishes, the boundaries included: a lower bound of exactly 0
holds a rung, the smallest positive one lets it on to its matched run; a gain that passes
without a matched run (or with a rejecting one) holds it; the first rung to pass its own gates
has nothing to beat and is a first approval only where its decision promotes. The reasons are
the words `ilgate ladder run` prints and ladder.json stores (test_ladder_rule.py checks them
end to end).
"""

from __future__ import annotations

import pytest

from ilgate.decision import FIRST_APPROVAL
from ilgate.ladder.gain import Gain, RunEvidence, RungVerdict, judge_rung, passes_gain_rule

OWN = "reports/run-own/decision.json"
MATCHED = "reports/run-matched/decision.json"
FAILED_BOUND = "simulation: success_rate.ci_low >= 0.5 (0.3)"

PASSED = RunEvidence(decision="promote", own_gates=True, decision_path=OWN)
FAILED = RunEvidence(decision="reject", own_gates=False, missed=FAILED_BOUND,
                     blocking="gate simulation failed", decision_path=OWN)
NO_FIRST = RunEvidence(decision="reject", own_gates=True, decision_path=OWN,
                       blocking="first approvals are off; run with --baseline")
NO_FIRST_UNREAD = RunEvidence(decision="reject", own_gates=True, decision_path=OWN)  # no blocking on file
MATCH_PROMOTES = RunEvidence(decision="promote", own_gates=True, decision_path=MATCHED)
MATCH_REJECTS = RunEvidence(decision="reject", own_gates=False, missed="simulation: paired loss",
                            decision_path=MATCHED)


def gain(ci_low: float, value: float = 0.4, ci_high: float = 0.55) -> Gain:
    return Gain(gain=value, ci_low=ci_low, ci_high=ci_high, seeds=2, baseline_seeds=2, seeds_left_out=0,
                episodes=40)


GAIN_RULE = "no independent gain over bc (gain lower bound {low} is not above zero)"
GAIN_MISSED = "the gain rule: paired gain over bc lower bound {low} is not above 0"

CASES = {
    # own gates come first: whatever lies below it, a rung its own gates reject is held
    "own gates fail, first rung": (FAILED, None, None, None, RungVerdict(
        promoted=False, missed=FAILED_BOUND,
        reason=f"rejected by its own gates ({FAILED_BOUND}); never a baseline (see {OWN})")),
    "own gates fail, gain and matched run promote": (FAILED, "bc", gain(0.25), MATCH_PROMOTES, RungVerdict(
        promoted=False, missed=FAILED_BOUND,
        reason=f"rejected by its own gates ({FAILED_BOUND}); never a baseline (see {OWN})")),
    # nothing approved below: a first approval, where the gate file allows one
    "first rung, its decision promotes": (PASSED, None, None, None, RungVerdict(
        promoted=True, reason=FIRST_APPROVAL, first_approval=True)),
    "first rung, first approvals refused": (NO_FIRST, None, None, None, RungVerdict(
        promoted=False,
        missed="a first approval, which the gate file does not allow "
               "(first approvals are off; run with --baseline)",
        reason="passes its own gates, but no rung below it is approved and first approvals are off; "
               "run with --baseline")),
    "first rung, reject with no reason on file": (NO_FIRST_UNREAD, None, None, None, RungVerdict(
        promoted=False,
        missed="a first approval, which the gate file does not allow (its decision is reject)",
        reason="passes its own gates, but no rung below it is approved and its decision is reject")),
    # the gain rule: the lower bound strictly above zero
    "no paired episodes": (PASSED, "bc", None, None, RungVerdict(
        promoted=False, missed=GAIN_MISSED.format(low="n/a: no paired episodes"),
        reason=GAIN_RULE.format(low="n/a: no paired episodes"))),
    "lower bound exactly 0": (PASSED, "bc", gain(0.0), MATCH_PROMOTES, RungVerdict(
        promoted=False, missed=GAIN_MISSED.format(low="+0.000"), reason=GAIN_RULE.format(low="+0.000"))),
    "lower bound below 0, matched run ignored": (PASSED, "bc", gain(-0.1), MATCH_PROMOTES, RungVerdict(
        promoted=False, missed=GAIN_MISSED.format(low="-0.100"), reason=GAIN_RULE.format(low="-0.100"))),
    # then the matched gate run against the approved rung
    "gain passes, no matched run": (PASSED, "bc", gain(0.25), None, RungVerdict(
        promoted=False, missed="a matched gate run against bc",
        reason="gain over bc but no matched gate run against it")),
    "gain passes, matched run rejects": (PASSED, "bc", gain(0.25), MATCH_REJECTS, RungVerdict(
        promoted=False, missed="matched run against bc: simulation: paired loss",
        reason=f"gain over bc but the matched gate run rejects it (simulation: paired loss; {MATCHED})")),
    "gain passes, matched run promotes": (PASSED, "bc", gain(0.25), MATCH_PROMOTES, RungVerdict(
        promoted=True, reason="gain over bc +0.400 [+0.250, +0.550]")),
    "tiny positive lower bound, matched promotes": (PASSED, "bc", gain(1e-9), MATCH_PROMOTES, RungVerdict(
        promoted=True, reason="gain over bc +0.400 [+0.000, +0.550]")),
}


@pytest.mark.parametrize("own, over, g, matched, expected", CASES.values(), ids=CASES.keys())
def test_judge_rung(own, over, g, matched, expected):
    verdict = judge_rung(own, over, g, matched)
    assert verdict == expected
    assert (verdict.missed == "") is verdict.promoted  # a held rung always says what it missed


@pytest.mark.parametrize("g, passes", [(None, False), (gain(-0.2), False), (gain(0.0), False),
                                       (gain(-0.0), False), (gain(1e-12), True), (gain(0.3), True)])
def test_the_gain_rule_is_a_lower_bound_strictly_above_zero(g, passes):
    assert passes_gain_rule(g) is passes
