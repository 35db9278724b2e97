"""The types several packages share, at the bottom of the layering.

Gates produce :class:`GateResult`; the decision, the ledger, the report and ``gate check`` read
them. Thresholds (a value bound or a change bound against the baseline, in the manner of TFX
model validation) are judged here by :func:`evaluate`, so that the gates and whoever re-derives
a verdict from a report use one rule.

A threshold is one of two kinds:

- a **value bound**: ``lower <= value <= upper`` (either side may be left open);
- a **change bound** against the baseline, with a direction: for ``higher_is_better`` the
  candidate must satisfy ``candidate - baseline >= absolute`` and/or
  ``(candidate - baseline) / |baseline| >= relative``; for ``lower_is_better`` the
  inequalities flip (``<=``). So ``absolute = -0.05`` on a success rate tolerates a drop of
  five points, ``relative = 0.10`` on an error tolerates a 10 % increase. When both are
  given both must hold (as in TFX).

A change bound with no baseline cannot be evaluated: its verdict is ``not_evaluated`` and the
decision is marked ``rubber_stamp`` (see :mod:`ilgate.decision`).
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Frozen(BaseModel):
    """Base of every manifest, config and record: immutable, unknown keys refused."""

    model_config = ConfigDict(frozen=True, extra="forbid")


class Direction(StrEnum):
    HIGHER_IS_BETTER = "higher_is_better"
    LOWER_IS_BETTER = "lower_is_better"


class Verdict(StrEnum):
    PASS = "pass"
    FAIL = "fail"
    NOT_EVALUATED = "not_evaluated"


class Threshold(Frozen):
    """One bound on one metric, as written in the gate file."""

    metric: str = Field(description="metric name as the gate reports it, e.g. 'success_rate.bin.x0y1'")
    lower: float | None = Field(None, description="value bound: the metric must be >= lower")
    upper: float | None = Field(None, description="value bound: the metric must be <= upper")
    direction: Direction | None = Field(None, description="change bound: which way is better")
    absolute: float | None = Field(None, description="change bound on candidate - baseline")
    relative: float | None = Field(None, description="change bound on (candidate - baseline) / |baseline|")
    note: str = Field("", description="why the bound exists (shown in the report)")

    @model_validator(mode="after")
    def _one_kind(self) -> "Threshold":
        value = self.lower is not None or self.upper is not None
        change = self.direction is not None or self.absolute is not None or self.relative is not None
        if value == change:
            raise ValueError(
                f"threshold on {self.metric!r} must be either a value bound (lower/upper) or a "
                f"change bound (direction + absolute/relative), got "
                f"{self.model_dump(exclude_none=True, exclude={'note'})}")
        if change and self.direction is None:
            raise ValueError(f"change threshold on {self.metric!r} needs a direction "
                             f"({', '.join(d.value for d in Direction)})")
        if change and self.absolute is None and self.relative is None:
            raise ValueError(f"change threshold on {self.metric!r} needs absolute and/or relative")
        if value and self.lower is not None and self.upper is not None and self.lower > self.upper:
            raise ValueError(f"threshold on {self.metric!r}: lower > upper, got {self.lower} and {self.upper}")
        return self

    @property
    def kind(self) -> Literal["value", "change"]:
        return "value" if self.direction is None else "change"

    def describe(self) -> str:
        """The bound in words a reviewer reads, e.g. ``success_rate - baseline >= -0.05``."""
        m = self.metric
        if self.kind == "value":
            if self.lower is not None and self.upper is not None:
                return f"{self.lower:g} <= {m} <= {self.upper:g}"
            return f"{m} >= {self.lower:g}" if self.lower is not None else f"{m} <= {self.upper:g}"
        op = ">=" if self.direction == Direction.HIGHER_IS_BETTER else "<="
        parts = []
        if self.absolute is not None:
            parts.append(f"{m} - baseline {op} {self.absolute:g}")
        if self.relative is not None:
            parts.append(f"({m} - baseline) / |baseline| {op} {self.relative:g}")
        return " and ".join(parts)


class ThresholdResult(Frozen):
    """A threshold with the values it was judged on and its verdict."""

    threshold: Threshold
    kind: Literal["value", "change"]
    bound: str = Field(description="the bound in words (Threshold.describe)")
    value: float | None = Field(description="the candidate's metric value")
    baseline: float | None = Field(None, description="the baseline's value on the same frames / seeds")
    change: float | None = Field(None, description="candidate - baseline")
    relative_change: float | None = Field(None, description="(candidate - baseline) / |baseline|")
    verdict: Verdict
    reason: str = Field("", description="why it failed or was not evaluated")

    @property
    def metric(self) -> str:
        return self.threshold.metric


def _finite(x: float | int | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if x == x and abs(x) != float("inf") else None


def evaluate(threshold: Threshold, value: float | int | None, baseline: float | int | None,
             *, has_baseline: bool) -> ThresholdResult:
    """Judge one threshold. ``has_baseline`` says whether a baseline was run at all."""
    t = threshold
    v, b = _finite(value), _finite(baseline)
    common = dict(threshold=t, kind=t.kind, bound=t.describe(), value=v, baseline=b)
    if v is None:
        return ThresholdResult(**common, verdict=Verdict.FAIL,
                               reason=f"{t.metric} has no finite value (got {value!r})")
    if t.kind == "value":
        ok = (t.lower is None or v >= t.lower) and (t.upper is None or v <= t.upper)
        return ThresholdResult(**common, verdict=Verdict.PASS if ok else Verdict.FAIL,
                               reason="" if ok else f"{t.metric} = {v:.6g} violates {t.describe()}")
    if not has_baseline:
        return ThresholdResult(**common, verdict=Verdict.NOT_EVALUATED,
                               reason="no baseline checkpoint: change bound not evaluated")
    if b is None:
        return ThresholdResult(**common, verdict=Verdict.NOT_EVALUATED,
                               reason=f"the baseline has no finite {t.metric} (got {baseline!r})")
    higher = t.direction == Direction.HIGHER_IS_BETTER
    change = v - b
    better_or_equal = change >= 0 if higher else change <= 0
    checks = []
    if t.absolute is not None:
        checks.append(change >= t.absolute if higher else change <= t.absolute)
    relative = None
    if t.relative is not None:
        if b != 0:
            relative = change / abs(b)
            checks.append(relative >= t.relative if higher else relative <= t.relative)
        else:
            # Relative change from zero is unbounded: only "no worse than zero" can pass.
            checks.append(better_or_equal)
    ok = all(checks)
    reason = "" if ok else (f"{t.metric} = {v:.6g} against baseline {b:.6g} "
                            f"(change {change:+.6g}) violates {t.describe()}")
    return ThresholdResult(**common, change=change, relative_change=relative,
                           verdict=Verdict.PASS if ok else Verdict.FAIL, reason=reason)


Metrics = dict[str, float | int | None]


class GateStatus(StrEnum):
    PASS = "pass"
    FAIL = "fail"
    SKIPPED = "skipped"


class ArtifactRef(Frozen):
    name: str = Field(description="what the file holds")
    path: str = Field(description="POSIX path relative to the report folder")
    sha256: str


class GateResult(Frozen):
    gate: str
    owner: str = Field(description="who a failure returns to (seed 004 §5.2)")
    status: GateStatus
    reason: str = Field("", description="why it failed or was skipped")
    metrics: Metrics = Field(default_factory=dict, description="the candidate's metrics, flat names")
    baseline_metrics: Metrics | None = Field(None, description="the baseline on the same frames/seeds")
    thresholds: list[ThresholdResult] = Field(default_factory=list)
    details: dict[str, Any] = Field(default_factory=dict, description="structured data for the report's plots")
    artifacts: list[ArtifactRef] = Field(default_factory=list)
    evidence: dict[str, str] = Field(default_factory=dict,
                                     description="promotion-checklist item id -> evidence line")

    @property
    def failed(self) -> list[ThresholdResult]:
        return [t for t in self.thresholds if t.verdict == Verdict.FAIL]

    @property
    def not_evaluated(self) -> list[ThresholdResult]:
        return [t for t in self.thresholds if t.verdict == Verdict.NOT_EVALUATED]
