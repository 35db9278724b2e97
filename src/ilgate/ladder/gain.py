"""A rung's gain over another, and the ladder's rule that promotes a rung on it.

The gain is paired over evaluation episodes and resampled over training seeds.

Every rung is rolled out on the same held-out simulator seeds, so its episodes pair with any
other rung's. ``outcomes[training seed][episode]`` per rung; a training seed whose gate run
stopped before the simulation gate has no outcomes and is left out (and counted), never
padded with made-up failures or successes.

`judge_rung` is the promotion rule itself, with no I/O: a rung rejected by its own gates is
held; the first rung that passes is a first approval where its own decision promotes; a later
rung needs the lower bound of its gain over the approved rung above zero (`passes_gain_rule`)
and then a matched gate run, with that rung as its baseline, that promotes it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
from pydantic import Field

from ilgate.decision import FIRST_APPROVAL
from ilgate.statistics import mcnemar_exact
from ilgate.verdicts import Frozen

BOOTSTRAP = 2000
BOOTSTRAP_SEED = 0  # the interval is part of the hashed ladder report


class Gain(Frozen):
    """Success of a rung minus another's on the same episodes, with its paired-bootstrap 95 % interval."""

    gain: float
    ci_low: float = Field(description="2.5 % quantile: the promotion rule asks it to be above zero")
    ci_high: float
    seeds: int = Field(description="the candidate rung's training seeds with outcomes")
    baseline_seeds: int = Field(description="the other rung's training seeds with outcomes")
    seeds_left_out: int = Field(
        description="training seeds of either rung whose run stopped before simulation"
    )
    episodes: int = Field(description="matched evaluation episodes per seed")
    p_value: float | None = Field(None, description="exact McNemar (one-sided) when each rung has one seed")


def _with_outcomes(rows: Sequence[Sequence[bool]]) -> list[list[float]]:
    return [[float(x) for x in r] for r in rows if len(r)]


def paired_gain(cand: Sequence[Sequence[bool]], base: Sequence[Sequence[bool]], seed: int = BOOTSTRAP_SEED
                ) -> Gain | None:
    """Gain in success of ``cand`` over ``base``: [training seed][evaluation episode] outcomes.

    Resamples training seeds of each rung independently and evaluation episodes jointly (they
    share simulator seeds), so the interval reflects both sources of variance. None when either
    rung has no seed with outcomes. Seeds are matched on their common episodes (every run of
    one ladder rolls out the same seeds in the same order, so that is all of them).
    """
    c_rows, b_rows = _with_outcomes(cand), _with_outcomes(base)
    if not c_rows or not b_rows:
        return None
    n_eval = min(len(r) for r in (*c_rows, *b_rows))
    c = np.array([r[:n_eval] for r in c_rows])  # (S_c, E)
    b = np.array([r[:n_eval] for r in b_rows])  # (S_b, E)
    rng = np.random.default_rng(seed)
    e = rng.integers(0, n_eval, (BOOTSTRAP, n_eval))  # (B, E) episodes, shared by both rungs
    sc = rng.integers(0, c.shape[0], (BOOTSTRAP, c.shape[0]))  # (B, S_c)
    sb = rng.integers(0, b.shape[0], (BOOTSTRAP, b.shape[0]))  # (B, S_b)
    c_means = c[sc[:, :, None], e[:, None, :]].mean(axis=(1, 2))  # (B,)
    b_means = b[sb[:, :, None], e[:, None, :]].mean(axis=(1, 2))  # (B,)
    gains = c_means - b_means
    p = mcnemar_exact(c[0] > 0.5, b[0] > 0.5) if c.shape[0] == b.shape[0] == 1 else None
    return Gain(gain=float(c.mean() - b.mean()), ci_low=float(np.quantile(gains, 0.025)),
                ci_high=float(np.quantile(gains, 0.975)), seeds=c.shape[0], baseline_seeds=b.shape[0],
                seeds_left_out=len(cand) - c.shape[0] + len(base) - b.shape[0], episodes=n_eval, p_value=p)


class PairedRow(Frozen):
    """One cell of the ladder's table of paired differences (for information: it promotes nothing)."""

    stage: str
    over: str
    gain: Gain | None = Field(description="None: one of the two rungs has no simulation outcomes")


def pairwise(stages: Sequence[str], outcomes: Mapping[str, Sequence[Sequence[bool]]]) -> list[PairedRow]:
    """Every rung's paired gain over every lower rung, in ladder order."""
    return [PairedRow(stage=s, over=lower, gain=paired_gain(outcomes[s], outcomes[lower]))
            for i, s in enumerate(stages) for lower in stages[:i]]


def describe(g: Gain | None) -> str:
    if g is None:
        return "no paired episodes"
    p = f", McNemar p {g.p_value:.3g}" if g.p_value is not None else ""
    left = f", {g.seeds_left_out} seed(s) without outcomes left out" if g.seeds_left_out else ""
    return f"{g.gain:+.3f} [{g.ci_low:+.3f}, {g.ci_high:+.3f}]{p}{left}"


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

    own: the rung's representative's own gate run. over: the previous approved rung (None: none
    yet, so this is a first approval at most). gain: the rung's paired gain over ``over``.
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
    """The lowest rung that passes its own gates: approved only where its decision promotes it
    (the gate file may not allow a first approval)."""
    if own.decision == "promote":
        return RungVerdict(promoted=True, reason=FIRST_APPROVAL, first_approval=True)
    why = own.blocking or "its decision is reject"
    return RungVerdict(promoted=False, missed=f"a first approval, which the gate file does not allow ({why})",
                       reason=f"passes its own gates, but no rung below it is approved and {why}")
