"""A rung's gain over another, and the ladder's rule that promotes a rung on it.

Every rung is rolled out on the same held-out simulator seeds, so its episodes pair with any
other rung's. ``outcomes[training seed][episode]`` per rung; a training seed whose gate run
stopped before the simulation gate has no outcomes and is left out (and counted), never
padded with made-up failures or successes.

**The gain** (`paired_gain`) is mean(candidate seed rates) - mean(baseline seed rates), each
training seed's rate taken on the shared episodes, with a Welch t interval over training seeds
(unequal variances, Welch–Satterthwaite df). Its lower bound is one-sided 97.5 %, so a rung of
no true gain passes `passes_gain_rule` 2.5 % of the time (nominal). With 3 training seeds the
between-seed variance is what matters, and a bootstrap over 3 seeds underestimates it: the
previous rule (the bootstrap's 2.5 % quantile above zero) passed 6.3–6.5 % of equal rungs in
issue 22's simulation and 5.1 % in benchmarks/bench_gain_rule.py's where seeds differ in true
success by sd 0.27; this one passes 1.4–1.9 % at every spread the benchmark tries (2.3 % at
most with a rung x episode interaction, which it cannot see: see `paired_gain`). The price
is power, with about 4 df: a true gain of +0.3 passes 69 % of the time where seeds agree,
15 % where they differ by sd 0.27 (more training seeds are the way to more). With one training
seed on either side there is no between-seed variance to estimate, and the gain falls back to
the episodes: the exact McNemar test with one seed per rung, a paired t interval on the
per-episode differences otherwise (and where the seed rates of both rungs show no spread at
all, which Welch would turn into an interval of no width). ``Gain.method`` says which.

**First approval** (`judge_rung`) is offered to each rung in turn, lowest first, until one is
approved (the lowest rung, bc, is the one that shows plain BC failing, so offering it to that rung
alone would leave a ladder nothing to approve). Offered to R rungs on shared seeds at the bar's
full level, P(some rung first-approved) grows with R (4 rungs of true success 0.45 at a bar of
Wilson lower bound >= 0.5 on 20 episodes: 2.35 % against one rung's 0.64 %). So the level is
split: each rung's own gate run — the run its first approval rests on — judges every bound at
alpha / R (``ladder run`` passes R to ``run_gates(rungs=R)``, recorded in the run options and so
re-derived by ``gate check``), and by Bonferroni the ladder's false first-approval rate is at most
the bar's alpha (2.5 % one-sided), whatever the correlation between rungs. A rung rejected by its
own gates is held; a higher rung with an approved rung below it needs the lower bound of its gain
over that rung above zero (`passes_gain_rule`) and then a matched gate run, with that rung as its
baseline, that promotes it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
from pydantic import Field

from ilgate.decision import FIRST_APPROVAL
from ilgate.statistics import mcnemar_exact, t_interval, welch_interval
from ilgate.verdicts import Frozen

ALPHA = 0.025  # one-sided: the lower bound of a two-sided 95 % interval, as the previous rule's
CONFIDENCE = 1 - 2 * ALPHA

GainMethod = Literal["welch-seeds", "mcnemar-exact", "paired-t-episodes", "bootstrap"]
METHODS: dict[str, str] = {  # each in the few words the report's gain cells print
    "welch-seeds": "Welch t over seeds",
    "mcnemar-exact": "exact McNemar",
    "paired-t-episodes": "paired t over episodes",
    "bootstrap": "bootstrap (previous rule)",
}

# The rule in the words ladder.json and ladder.md state it in.
FIRST_APPROVAL_RULE = (
    "first approval is offered to each rung in turn, lowest first, each rung's own run judged at "
    "alpha / {rungs} ({rungs} rungs), so the ladder's false first-approval rate is at most the bar's "
    "alpha (2.5 % one-sided, Bonferroni); a higher rung is promoted over an approved rung below it "
    "only on its gain and a matched run"
)
GAIN_RULE = (
    "a higher rung's gain in success over the approved rung below it needs its one-sided 97.5 % lower "
    "bound above zero (nominal false-gain rate 2.5 %): Welch t over training seeds (each seed's "
    "success rate on the shared episodes); with one seed on either side, exact McNemar (one seed per "
    "rung) or a paired t over episodes, which carry no between-seed variance"
)
class Gain(Frozen):
    """Success of a rung minus another's on the same episodes, with its 95 % interval (``method``)."""

    gain: float
    ci_low: float = Field(description="one-sided 97.5 % lower bound: the promotion rule asks it above zero")
    ci_high: float
    seeds: int = Field(description="the candidate rung's training seeds with outcomes")
    baseline_seeds: int = Field(description="the other rung's training seeds with outcomes")
    seeds_left_out: int = Field(
        description="training seeds of either rung whose run stopped before simulation"
    )
    episodes: int = Field(description="matched evaluation episodes per seed")
    p_value: float | None = Field(None, description="exact McNemar (one-sided) when each rung has one seed")
    # A ladder.json written before the Welch rule has no method: its interval was the bootstrap.
    method: GainMethod = Field("bootstrap", description="how the interval was obtained (METHODS)")
    df: float | None = Field(None, description="the t interval's degrees of freedom (None: not a t interval)")


def _with_outcomes(rows: Sequence[Sequence[bool]]) -> list[list[float]]:
    return [[float(x) for x in r] for r in rows if len(r)]


def paired_gain(cand: Sequence[Sequence[bool]], base: Sequence[Sequence[bool]]) -> Gain | None:
    """Gain in success of ``cand`` over ``base``: [training seed][evaluation episode] outcomes.

    None when either rung has no seed with outcomes. Seeds are matched on their common episodes
    (every run of one ladder rolls out the same seeds in the same order, so that is all of them).
    """
    c_rows, b_rows = _with_outcomes(cand), _with_outcomes(base)
    if not c_rows or not b_rows:
        return None
    n_eval = min(len(r) for r in (*c_rows, *b_rows))
    c = np.array([r[:n_eval] for r in c_rows])  # (S_c, E)
    b = np.array([r[:n_eval] for r in b_rows])  # (S_b, E)
    gain = float(c.mean() - b.mean())  # = mean of seed rates minus mean of seed rates: E is shared
    counts = dict(seeds=c.shape[0], baseline_seeds=b.shape[0],
                  seeds_left_out=len(cand) - c.shape[0] + len(base) - b.shape[0], episodes=n_eval)
    if c.shape[0] == b.shape[0] == 1:
        low, high = _mcnemar_interval(c[0] > 0.5, b[0] > 0.5)
        return Gain(gain=gain, ci_low=low, ci_high=high, p_value=mcnemar_exact(c[0] > 0.5, b[0] > 0.5),
                    method="mcnemar-exact", **counts)
    if c.shape[0] > 1 and b.shape[0] > 1:
        # Both rungs' seed rates are taken on the same episodes, so across draws of episodes they
        # are positively correlated through episode difficulty, and Welch treats the rungs as
        # independent: were the episodes' variance in the seed variances, leaving out the
        # covariance would be conservative. It is in neither (every seed of a rung saw the same
        # episodes) and the shared part cancels in the gain, so given the episodes Welch's
        # variance is the gain's. What no seed variance shows is a rung x episode interaction (a
        # rung better on hard initial states, worse on easy ones): the interval is for the gain on
        # these episodes; benchmarks/bench_gain_rule.py measures what an interaction costs.
        _, low, high, df = welch_interval(c.mean(axis=1), b.mean(axis=1), CONFIDENCE)  # (S_c,), (S_b,)
        if not math.isnan(df):
            return Gain(gain=gain, ci_low=low, ci_high=high, method="welch-seeds", df=df, **counts)
    # One seed on one side (its between-seed variance cannot be estimated), or seed rates with no
    # spread on either (a zero-width interval is no evidence of certainty): pair the episodes.
    d = c.mean(axis=0) - b.mean(axis=0)  # (E,) per-episode difference of the seeds' mean outcomes
    if n_eval < 2:  # one pair: no variance at all, so no bound tighter than what a gain can be
        return Gain(gain=gain, ci_low=-1.0, ci_high=1.0, method="paired-t-episodes", **counts)
    _, low, high = t_interval(d, CONFIDENCE)
    return Gain(gain=gain, ci_low=low, ci_high=high, method="paired-t-episodes", df=float(n_eval - 1),
                **counts)


def _mcnemar_interval(cand: np.ndarray, base: np.ndarray) -> tuple[float, float]:
    """The gain's exact interval given its discordant pairs, one seed per rung.

    The candidate's wins among the n_d discordant pairs are Binomial(n_d, π) and the gain is
    n_d (2π - 1) / E; π's Clopper–Pearson bounds, one-sided ALPHA each, give the interval. Its
    lower bound is above zero exactly when the one-sided exact McNemar p is at most ALPHA (both
    are the same binomial tail), so the rule reads the bound and the report prints p beside it.
    """
    wins, losses = int(np.sum(cand & ~base)), int(np.sum(~cand & base))
    n_d = wins + losses
    if n_d == 0:  # no discordant pair: the paired outcomes agree everywhere, nothing to bound
        return 0.0, 0.0
    from scipy import stats as _sp  # here, as in ilgate.statistics: scipy.stats is slow to import
    low = float(_sp.beta.ppf(ALPHA, wins, losses + 1)) if wins else 0.0
    high = float(_sp.beta.ppf(1 - ALPHA, wins + 1, losses)) if losses else 1.0
    return n_d * (2 * low - 1) / cand.size, n_d * (2 * high - 1) / cand.size


class PairedRow(Frozen):
    """One cell of the ladder's table of paired differences (for information: it promotes nothing)."""

    stage: str
    over: str
    gain: Gain | None = Field(description="None: one of the two rungs has no simulation outcomes")


def pairwise(stages: Sequence[str], outcomes: Mapping[str, Sequence[Sequence[bool]]]) -> list[PairedRow]:
    """Every rung's paired gain over every lower rung, in ladder order."""
    return [PairedRow(stage=s, over=lower, gain=paired_gain(outcomes[s], outcomes[lower]))
            for i, s in enumerate(stages) for lower in stages[:i]]


def describe_method(g: Gain) -> str:
    """How the interval was obtained, in a few words: the method and, for a t interval, its df."""
    df = f", df {g.df:.1f}" if g.df is not None else ""
    return f"{METHODS[g.method]}{df}"


def describe(g: Gain | None) -> str:
    if g is None:
        return "no paired episodes"
    p = f", McNemar p {g.p_value:.3g}" if g.p_value is not None else ""
    left = f", {g.seeds_left_out} seed(s) without outcomes left out" if g.seeds_left_out else ""
    return f"{g.gain:+.3f} [{g.ci_low:+.3f}, {g.ci_high:+.3f}] ({describe_method(g)}{p}){left}"


class RunEvidence(Frozen):
    """What the promotion rule reads of one gate run (the rung's own, or its matched run)."""

    decision: Literal["promote", "reject"]
    own_gates: bool = Field(description="every gate ran and passed")
    missed: str = Field("", description="the first failed bound or gate, with its value (\"\": none)")
    blocking: str = Field("", description="the decision's blocking reasons, joined; \"\" when none were read")
    decision_path: str = Field(description="its decision.json, workspace-relative (the report cites it)")


class RungVerdict(Frozen):
    """The rule's answer for one rung, in the words the ladder report prints."""

    promoted: bool
    reason: str
    missed: str = Field("", description="what kept it from promotion, for the ladder's verdict line "
                                        "(\"\" when promoted)")
    first_approval: bool = Field(False, description="promoted with no approved rung below: value bounds only")


def passes_gain_rule(gain: Gain | None) -> bool:
    """The gain half of the rule: a lower bound strictly above zero (None: nothing paired, no gain)."""
    return gain is not None and gain.ci_low > 0


def judge_rung(own: RunEvidence, over: str | None, gain: Gain | None = None,
               matched: RunEvidence | None = None) -> RungVerdict:
    """Promote a rung or hold it, lowest rung first.

    own: the rung's representative's own gate run (judged at alpha / the ladder's rungs). over: the
    approved rung below it (None: none, and this rung is offered a first approval). gain: the
    rung's paired gain over ``over``.
    matched: the gate run with ``over`` as its baseline, run only once the gain rule passes; a
    rung whose gain passes but has no matched run is held.
    """
    if not own.own_gates:
        return RungVerdict(promoted=False, missed=own.missed,
                           reason=f"rejected by its own gates ({own.missed}); never a baseline "
                                  f"(see {own.decision_path})")
    if over is None:
        return _first_approval(own)
    if not passes_gain_rule(gain):
        low = "n/a: no paired episodes" if gain is None else f"{gain.ci_low:+.3f}"
        return RungVerdict(promoted=False,
                           missed=f"the gain rule: paired gain over {over} lower bound {low} is not above 0",
                           reason=f"no independent gain over {over} "
                                  f"(gain lower bound {low} is not above zero)")
    if matched is None:
        return RungVerdict(promoted=False, missed=f"a matched gate run against {over}",
                           reason=f"gain over {over} but no matched gate run against it")
    if matched.decision != "promote":
        return RungVerdict(promoted=False, missed=f"matched run against {over}: {matched.missed}",
                           reason=f"gain over {over} but the matched gate run rejects it "
                                  f"({matched.missed}; {matched.decision_path})")
    return RungVerdict(promoted=True,
                       reason=f"gain over {over} {gain.gain:+.3f} [{gain.ci_low:+.3f}, {gain.ci_high:+.3f}]")


def _first_approval(own: RunEvidence) -> RungVerdict:
    """A rung with no approved rung below it, passing its own gates: approved only where its
    decision promotes it (the gate file may not allow a first approval)."""
    if own.decision == "promote":
        return RungVerdict(promoted=True, reason=FIRST_APPROVAL, first_approval=True)
    why = own.blocking or "its decision is reject"
    return RungVerdict(promoted=False, missed=f"a first approval, which the gate file does not allow ({why})",
                       reason=f"passes its own gates, but no rung below it is approved and {why}")
