"""The ladder's promotion rule on its own (`judge_rung`): no training, no gate runs, no files.

One row per case the rule distinguishes, the boundaries included: a lower bound of exactly 0
holds a rung, the smallest positive one lets it on to its matched run; a gain that passes
without a matched run (or with a rejecting one) holds it; a rung with no approved rung below it
has nothing to beat and is a first approval only where its decision promotes (each rung's own run
judged at alpha / the rungs offered one, so the ladder's rate stays alpha). The reasons are the
words `ilgate ladder run` prints and ladder.json stores (test_ladder_rule.py checks them end to
end).

The last tests simulate the rule: the family-wise first-approval rate of a 4-rung ladder with the
level split is at most the bar's alpha, where the unsplit rule's was about four times one rung's.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from ilgate.decision import FIRST_APPROVAL
from ilgate.ladder.gain import (
    Gain,
    RunEvidence,
    RungVerdict,
    judge_rung,
    paired_gain,
    passes_gain_rule,
)
from ilgate.statistics import exact_interval, successes_needed
from tests.ladder.gain_world import draw_rungs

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
                episodes=40, method="welch-seeds", df=1.8)


GAIN_RULE = "no independent gain over bc (gain lower bound {low} is not above zero)"
GAIN_MISSED = "the gain rule: paired gain over bc lower bound {low} is not above 0"

CASES = {
    # own gates come first: whatever lies below it, a rung its own gates reject is held
    "own gates fail, lowest rung": (FAILED, None, None, None, None, RungVerdict(
        promoted=False, missed=FAILED_BOUND,
        reason=f"rejected by its own gates ({FAILED_BOUND}); never a baseline (see {OWN})")),
    "own gates fail, gain and matched run promote": (
        FAILED, "bc", "bc", gain(0.25), MATCH_PROMOTES, RungVerdict(
        promoted=False, missed=FAILED_BOUND,
        reason=f"rejected by its own gates ({FAILED_BOUND}); never a baseline (see {OWN})")),
    # the lowest rung, nothing below it: a first approval, where the gate file allows one
    "lowest rung, its decision promotes": (PASSED, None, None, None, None, RungVerdict(
        promoted=True, reason=FIRST_APPROVAL, first_approval=True)),
    "lowest rung, first approvals refused": (NO_FIRST, None, None, None, None, RungVerdict(
        promoted=False,
        missed="a first approval, which the gate file does not allow "
               "(first approvals are off; run with --baseline)",
        reason="passes its own gates, but no rung below it is approved and first approvals are off; "
               "run with --baseline")),
    "lowest rung, reject with no reason on file": (NO_FIRST_UNREAD, None, None, None, None, RungVerdict(
        promoted=False,
        missed="a first approval, which the gate file does not allow (its decision is reject)",
        reason="passes its own gates, but no rung below it is approved and its decision is reject")),
    # a higher rung with no approved rung below (the lower ones were rejected): offered a first approval
    "higher rung, lower ones rejected": (PASSED, None, None, None, None, RungVerdict(
        promoted=True, reason=FIRST_APPROVAL, first_approval=True)),
    "higher rung fails its own gates, lower ones rejected": (FAILED, None, None, None, None, RungVerdict(
        promoted=False, missed=FAILED_BOUND,
        reason=f"rejected by its own gates ({FAILED_BOUND}); never a baseline (see {OWN})")),
    # the gain rule: the lower bound strictly above zero
    "no paired episodes": (PASSED, "bc", "bc", None, None, RungVerdict(
        promoted=False, missed=GAIN_MISSED.format(low="n/a: no paired episodes"),
        reason=GAIN_RULE.format(low="n/a: no paired episodes"))),
    "lower bound exactly 0": (PASSED, "bc", "bc", gain(0.0), MATCH_PROMOTES, RungVerdict(
        promoted=False, missed=GAIN_MISSED.format(low="+0.000"), reason=GAIN_RULE.format(low="+0.000"))),
    "lower bound below 0, matched run ignored": (
        PASSED, "bc", "bc", gain(-0.1), MATCH_PROMOTES, RungVerdict(
        promoted=False, missed=GAIN_MISSED.format(low="-0.100"), reason=GAIN_RULE.format(low="-0.100"))),
    # then the matched gate run against the approved rung
    "gain passes, no matched run": (PASSED, "bc", "bc", gain(0.25), None, RungVerdict(
        promoted=False, missed="a matched gate run against bc",
        reason="gain over bc but no matched gate run against it")),
    "gain passes, matched run rejects": (PASSED, "bc", "bc", gain(0.25), MATCH_REJECTS, RungVerdict(
        promoted=False, missed="matched run against bc: simulation: paired loss",
        reason=f"gain over bc but the matched gate run rejects it (simulation: paired loss; {MATCHED})")),
    "gain passes, matched run promotes": (PASSED, "bc", "bc", gain(0.25), MATCH_PROMOTES, RungVerdict(
        promoted=True, reason="gain over bc +0.400 [+0.250, +0.550]")),
    "tiny positive lower bound, matched promotes": (
        PASSED, "bc", "bc", gain(1e-9), MATCH_PROMOTES, RungVerdict(
        promoted=True, reason="gain over bc +0.400 [+0.000, +0.550]")),
}


@pytest.mark.parametrize("own, _below, over, g, matched, expected", CASES.values(), ids=CASES.keys())
def test_judge_rung(own, _below, over, g, matched, expected):
    verdict = judge_rung(own, over, g, matched)
    assert verdict == expected
    assert (verdict.missed == "") is verdict.promoted  # a held rung always says what it missed


@pytest.mark.parametrize("g, passes", [(None, False), (gain(-0.2), False), (gain(0.0), False),
                                       (gain(-0.0), False), (gain(1e-12), True), (gain(0.3), True)])
def test_the_gain_rule_is_a_lower_bound_strictly_above_zero(g, passes):
    assert passes_gain_rule(g) is passes


# ---- the ladder's walk over rungs, as `ilgate ladder run` makes it ------------------------------
def walk(names: list[str], own: list[RunEvidence], outcomes: dict[str, np.ndarray]) -> list[RungVerdict]:
    """judge_rung over the rungs in ladder order; a rung's own evidence stands in for its matched run."""
    approved, verdicts = None, []
    for name, evidence in zip(names, own, strict=True):
        g = paired_gain(outcomes[name], outcomes[approved]) if evidence.own_gates and approved else None
        matched = evidence if passes_gain_rule(g) else None
        verdict = judge_rung(evidence, approved, g, matched)
        approved = name if verdict.promoted else approved
        verdicts.append(verdict)
    return verdicts


def test_the_next_rung_is_first_approved_when_the_lowest_fails():
    outcomes = {"bc": [[True] * 8 + [False] * 12], "chunked": [[True] * 19 + [False]],
                "act": [[True] * 20]}
    bc, chunked, act = walk(["bc", "chunked", "act"], [FAILED, PASSED, PASSED], outcomes)
    assert not bc.promoted and bc.reason.startswith("rejected by its own gates")
    assert chunked.first_approval and chunked.reason == FIRST_APPROVAL
    # act is compared with chunked, the approved rung below it, not offered a first approval
    assert not act.first_approval and not act.promoted
    assert act.reason.startswith("no independent gain over chunked")
    # where the lowest passes, the next is compared with it (and chunked's 19/20 beats 8/20)
    bc, chunked, act = walk(["bc", "chunked", "act"], [PASSED, PASSED, PASSED], outcomes)
    assert bc.first_approval and chunked.promoted and not chunked.first_approval
    assert chunked.reason.startswith("gain over bc +0.550")
    assert not act.promoted and act.reason.startswith("no independent gain over chunked")


def test_the_family_wise_first_approval_rate_stays_alpha_with_the_split():
    # 4 rungs of true success 0.5 (the bar) on shared episodes, 60 each, each rung's own run judged at
    # alpha / 4 (exact lower bound >= 0.5 at one-sided 0.025 / 4): the ladder first-approves some rung
    # at most 2.5 % of the time; unsplit, it is several times one rung's.
    n, draws, rungs = 60, 20_000, 4
    split = successes_needed(n, 0.5, 0.025 / rungs)
    unsplit = successes_needed(n, 0.5)
    assert exact_interval(split, n, 0.025 / rungs)[0] >= 0.5 > exact_interval(split - 1, n, 0.025 / rungs)[0]
    outcomes = draw_rungs(np.random.default_rng(22), draws, [0.5] * rungs, sd=0.0, seeds=1, episodes=n)
    names = ["bc", "chunked", "act", "diffusion"]

    def family_rate(needed: int) -> float:
        passes = outcomes.sum(axis=3)[:, :, 0] >= needed  # (D, R): each rung's own gates
        return float(np.mean([
            any(v.first_approval for v in walk(names, [PASSED if ok else FAILED for ok in row],
                                               dict(zip(names, o, strict=True))))
            for row, o in zip(passes, outcomes, strict=True)]))

    rate = family_rate(split)
    se = np.sqrt(0.025 * 0.975 / draws)
    assert rate <= 0.025 + 3 * se, rate
    single = float(stats.binom.sf(unsplit - 1, n, 0.5))  # one rung at the full level
    assert family_rate(unsplit) > single + 10 * se  # the rule without the split is well above alpha
