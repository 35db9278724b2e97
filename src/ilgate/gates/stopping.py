"""When a sequential closed-loop gate may stop: every success bound decided, or one failed.

A gate run with ``sequential = true`` (or ``gate run --sequential``) rolls out its seeds in
batches and, after each batch, reads anytime-valid bounds (:mod:`ilgate.sequential`) on the
outcomes so far, in seed order:

- a value bound on ``success_rate.ci_low`` (``lower = 0.5``) is *decided pass* when the lower end
  of the success rate's confidence sequence reaches it, *decided fail* when the upper end falls
  below it;
- a change bound on success (``absolute = -0.15``) is decided pass when the betting test shows
  the paired difference above its margin, decided fail when the mirrored test shows it below.

The gate stops as soon as one bound is decided fail (the gate fails whatever comes next) or
every one is decided pass; otherwise at its maximum, ``episodes``, where an undecided bound is
judged on what the bound says there (a value bound below its lower end fails; a change bound not
shown fails). Because the bounds hold at every look at once, stopping on them keeps each bound's
error rate: "roll out more until it passes" is valid by construction. Other bounds of the gate
(rates, counts) do not steer the stopping; they are judged on the episodes run.

Each bound is read at the level the fixed design uses, divided by the attempts the gate file
allows (:class:`ilgate.verdicts.Rules`): 2.5 % one-sided for the value bound (as the exact one),
5 % for the change bound.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ilgate import sequential
from ilgate.errors import ConfigError
from ilgate.gates.sizing import change_margin
from ilgate.statistics import VALUE_ALPHA
from ilgate.verdicts import Rules, Threshold

SUCCESS = "success_rate"
SUCCESS_LOW = "success_rate.ci_low"


@dataclass(frozen=True)
class Look:
    """What one look after a batch found."""

    episodes: int
    decided: dict[str, str]  # bound -> "pass" | "fail" | "open"

    @property
    def stop(self) -> bool:
        states = set(self.decided.values())
        return "fail" in states or (bool(states) and states == {"pass"})


@dataclass(frozen=True)
class StoppingRule:
    """The success bounds a sequential gate stops on, at their levels."""

    value_bounds: tuple[Threshold, ...]  # lower bounds on success_rate.ci_low
    change_bounds: tuple[Threshold, ...]  # absolute change bounds on success_rate
    value_alpha: float
    change_alpha: float

    @classmethod
    def for_gate(cls, thresholds: Sequence[Threshold], rules: Rules, has_baseline: bool) -> StoppingRule:
        value = tuple(
            t for t in thresholds if t.kind == "value" and t.metric == SUCCESS_LOW and t.lower is not None
        )
        change = (
            tuple(
                t for t in thresholds if has_baseline and t.metric == SUCCESS and change_margin(t) is not None
            )
            if has_baseline
            else ()
        )
        return cls(
            value_bounds=value,
            change_bounds=change,
            value_alpha=VALUE_ALPHA / rules.attempts,
            change_alpha=rules.level,
        )

    def smallest_decisive(self) -> int:
        """The fewest episodes at which the best possible outcomes decide every value bound (the
        maximum must not be below it, or the sequential gate could only fail)."""
        need = 1
        for t in self.value_bounds:
            assert t.lower is not None
            if t.lower >= 1.0:
                return 10**9  # no run of successes clears it
            n = 1
            while sequential.mixture_interval(n, n, self.value_alpha)[0] < t.lower:
                n = n + 1 if n < 64 else n * 2  # past 64, a doubling bound is enough for the check
            need = max(need, n)
        return need

    def check(self, maximum: int, gate: str) -> None:
        """ConfigError when ``maximum`` episodes could never decide a value bound."""
        need = self.smallest_decisive()
        if maximum < need:
            raise ConfigError(
                f"gate {gate}: sequential with at most {maximum} episode(s), but even {need} "
                f"successes in a row are needed before the anytime-valid bound can clear "
                f"{', '.join(t.describe() for t in self.value_bounds)}: raise episodes to >= {need}"
            )

    def look(self, candidate: Sequence[bool], baseline: Sequence[bool] | None) -> Look:
        decided: dict[str, str] = {}
        if self.value_bounds:
            low, high = sequential.success_sequence(candidate, self.value_alpha)
            for t in self.value_bounds:
                assert t.lower is not None
                decided[t.describe()] = "pass" if low >= t.lower else "fail" if high < t.lower else "open"
        if self.change_bounds and baseline is not None:
            c = [float(x) for x in candidate]
            b = [float(x) for x in baseline]
            for t in self.change_bounds:
                margin = change_margin(t)
                assert margin is not None
                if not -1.0 < margin < 1.0:
                    decided[t.describe()] = "pass" if margin <= -1.0 else "fail"
                    continue
                lower_better = t.direction is not None and t.direction.value == "lower_is_better"
                cc, bb = (b, c) if lower_better else (c, b)
                bet = sequential.betting_test(cc, bb, margin, self.change_alpha)
                decided[t.describe()] = "pass" if bet.passed else "fail" if bet.failed else "open"
        return Look(episodes=len(candidate), decided=decided)
