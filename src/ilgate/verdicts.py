"""The types several packages share, at the bottom of the layering.

Gates produce :class:`GateResult`; the decision, the ledger, the report and ``gate check`` read
them. Thresholds (a value bound or a change bound against the baseline, in the manner of TFX
model validation) are judged here by :func:`evaluate`, so that the gates and whoever re-derives
a verdict from a report use one rule.

A threshold is one of two kinds:

- a **value bound**: ``lower <= value <= upper`` (either side may be left open). Bounds may sit
  on interval bounds a gate reports (``success_rate.ci_low``), not only on point estimates.
- a **change bound** against the baseline, with a direction: for ``higher_is_better`` the
  candidate must satisfy ``candidate - baseline >= absolute`` and/or
  ``(candidate - baseline) / |baseline| >= relative``; for ``lower_is_better`` the
  inequalities flip (``<=``). So ``absolute = -0.05`` on a success rate tolerates a drop of
  five points, ``relative = 0.10`` on an error tolerates a 10 % increase. When both are
  given both must hold (as in TFX).

A change bound is a **paired test** on the matched units both arms ran (the same simulator
seeds, the same test frames), never a comparison of two point estimates: with the gain
signed so that higher is better (``candidate - baseline``, or ``baseline - candidate`` for
``lower_is_better``) it passes when the gain is shown to be at least the bound, signed the same
way (``absolute = 0.005`` on an error reads "gain >= -0.005"), at one-sided alpha = 5 % divided by
the attempts the gate file allows (:class:`Rules`): for success outcomes by an exact
non-inferiority test at the margin (:mod:`ilgate.noninferiority`; anytime-valid betting,
:mod:`ilgate.sequential`, when the gate ran sequentially), for other metrics by the seeded paired
bootstrap's lower bound over the sorted pairs (:mod:`ilgate.statistics`). Reports from evaluator
v1 are re-judged by v1's rule (the bootstrap everywhere, McNemar's p beside it). The gate hands
the matched values over in ``GateResult.paired``; a change bound whose metric has none is a
:class:`~ilgate.errors.ConfigError`, since no honest verdict exists. Everything the verdict
rests on is recorded in :class:`ThresholdResult`, so ``gate check`` re-derives it from
report.json alone.

A change bound with no baseline cannot be evaluated: its verdict is ``not_evaluated``, and a
promotion without a baseline is a first approval (value bounds only), where the gate file allows
one (see :mod:`ilgate.decision`).
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any, ClassVar, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    model_serializer,
    model_validator,
)

from ilgate import noninferiority, sequential
from ilgate.errors import ConfigError
from ilgate.statistics import detectable_difference, paired_difference


class Frozen(BaseModel):
    """Base of every manifest, config and record: immutable, unknown keys refused."""

    model_config = ConfigDict(frozen=True, extra="forbid")


class Grown(Frozen):
    """A frozen model that gained fields after records of it were hashed: each field named in
    ``UNWRITTEN_AT_DEFAULT`` is written only when it differs from its default, so a record made
    before the field existed keeps its content, and so its digest and id."""

    UNWRITTEN_AT_DEFAULT: ClassVar[tuple[str, ...]] = ()

    @model_serializer(mode="wrap")
    def _without_new_defaults(self, handler: SerializerFunctionWrapHandler):
        out = handler(self)
        if isinstance(out, dict):
            for name in self.UNWRITTEN_AT_DEFAULT:
                if name in out and getattr(self, name) == type(self).model_fields[name].get_default(
                        call_default_factory=True):
                    out.pop(name)
        return out


class Direction(StrEnum):
    HIGHER_IS_BETTER = "higher_is_better"
    LOWER_IS_BETTER = "lower_is_better"


class Verdict(StrEnum):
    PASS = "pass"
    FAIL = "fail"
    NOT_EVALUATED = "not_evaluated"
    SKIPPED = "skipped"  # an optional bound on a metric this run cannot report (no such dimension)


class Threshold(Grown):
    """One bound on one metric, as written in the gate file."""

    # TOML has nan and inf (and 1e400 reads as inf): a bound that is not finite judges nothing.
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
    UNWRITTEN_AT_DEFAULT = ("optional",)  # gate files from before the key keep their digests

    metric: str = Field(description="metric name as the gate reports it, e.g. 'success_rate.bin.x0y1'")
    lower: float | None = Field(None, description="value bound: the metric must be >= lower")
    upper: float | None = Field(None, description="value bound: the metric must be <= upper")
    direction: Direction | None = Field(None, description="change bound: which way is better")
    absolute: float | None = Field(None, description="change bound on candidate - baseline")
    relative: float | None = Field(None, description="change bound on (candidate - baseline) / |baseline|")
    note: str = Field("", description="why the bound exists (shown in the report)")
    optional: bool = Field(
        False, description="a run that cannot report the metric (a robot with no gripper has no "
                           "action_l1.dim.gripper) skips the bound with the reason instead of failing")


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
            raise ValueError(
                f"threshold on {self.metric!r}: lower > upper, got {self.lower} and {self.upper}"
            )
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


class PairedValues(Grown):
    """One metric's values per matched unit for both arms: what a change bound is tested on."""

    UNWRITTEN_AT_DEFAULT = ("design",)  # reports from before the key keep their digests

    unit: Literal["episode", "frame"] = Field(
        description="one pair: an evaluation episode (same seed) or a test frame"
    )
    keys: list[int] = Field(description="the matched units in order: episode seeds or test-frame rows")
    candidate: list[float]
    baseline: list[float]
    binary: bool = Field(False, description="success/failure outcomes: exact McNemar beside the bootstrap")
    aggregate: Literal["mean", "sum"] = Field(
        "mean", description="the metric is the mean (or sum) over units"
    )
    design: Literal["fixed", "sequential"] = Field(
        "fixed", description="fixed: the units were fixed in advance (exact test); sequential: rolled out "
                             "in batches until decided (anytime-valid test, in key order)")


    @model_validator(mode="after")
    def _matched(self) -> "PairedValues":
        n = len(self.keys)
        if n == 0 or len(self.candidate) != n or len(self.baseline) != n:
            raise ValueError(f"paired values need one candidate and one baseline value per key, got "
                             f"{n} keys, {len(self.candidate)} and {len(self.baseline)} values")
        bad = [x for x in (*self.candidate, *self.baseline) if x != x or abs(x) == float("inf")]
        if bad:
            raise ValueError(f"paired values must be finite, got {bad[0]!r}")
        return self


class ThresholdResult(Frozen):
    """A threshold with the values it was judged on and its verdict."""

    threshold: Threshold
    kind: Literal["value", "change"]
    bound: str = Field(description="the bound in words (Threshold.describe)")
    value: float | None = Field(description="the candidate's metric value")
    baseline: float | None = Field(None, description="the baseline's value on the same frames / seeds")
    change: float | None = Field(None, description="candidate - baseline")
    relative_change: float | None = Field(None, description="(candidate - baseline) / |baseline|")
    # A change bound's paired test (absent for value bounds and unevaluated change bounds).
    test: str | None = Field(
        None, description="the paired test, e.g. 'paired bootstrap (...) + exact McNemar'"
    )
    pairs: int | None = Field(None, description="matched units (episodes or frames) the test ran on")
    unit: str | None = Field(None, description="what one pair is: 'episode' (same seed) or 'frame'")
    gain: float | None = Field(
        None, description="paired gain, signed so higher is better, on the metric's scale"
    )
    gain_lower: float | None = Field(None, description="its one-sided 95 % lower bound")
    relative_gain: float | None = Field(None, description="gain / |baseline|")
    relative_gain_lower: float | None = Field(None, description="its one-sided 95 % lower bound")
    required: float | None = Field(None, description="what gain_lower must reach (absolute, signed as gain)")
    relative_required: float | None = Field(None, description="what relative_gain_lower must reach")
    p_value: float | None = Field(
        None, description="the change bound's one-sided p-value: non-inferiority at the required margin "
                          "for binary outcomes (exact, or anytime-valid when sequential); evaluator v1: "
                          "exact McNemar (superiority)")
    alpha: float | None = Field(None, description="the one-sided level the bound was judged at "
                                                  "(alpha / attempts allowed)")
    detectable: float | None = Field(
        None, description="smallest gain (metric's scale) these pairs detect at one-sided 5 % with 80 % "
                          "power (binary: worst-case spread)")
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


class Rules(Frozen):
    """How a change bound is judged: the level and the evaluator version's method."""

    alpha: float = Field(noninferiority.ALPHA, gt=0, lt=1,
                         description="one-sided level of a change bound before dividing by attempts")
    attempts: int = Field(1, ge=1,
                          description="attempts the gate file allows: each is judged at alpha / attempts")
    legacy: bool = Field(False, description="evaluator v1: the percentile bootstrap for every change bound "
                                            "(re-deriving reports from before the exact test)")

    @property
    def level(self) -> float:
        return self.alpha / self.attempts


RULES = Rules()


def judge(threshold: Threshold, metrics: dict[str, Any], baseline_metrics: dict[str, Any] | None, *,
          has_baseline: bool, paired: PairedValues | None = None,
          rules: Rules = RULES) -> ThresholdResult | None:
    """:func:`evaluate` on the metric as a run reported it; None when the run did not report it and
    the bound is not optional (the caller's error: a typo or a metric this robot cannot have)."""
    if threshold.metric not in metrics:
        if not threshold.optional:
            return None
        return ThresholdResult(threshold=threshold, kind=threshold.kind, bound=threshold.describe(),
                               value=None, verdict=Verdict.SKIPPED,
                               reason=f"optional: {threshold.metric} is not reported by this run (this robot "
                                      "or gate has no such metric)")
    base = baseline_metrics.get(threshold.metric) if baseline_metrics else None
    return evaluate(threshold, metrics[threshold.metric], base, has_baseline=has_baseline, paired=paired,
                    rules=rules)


def evaluate(threshold: Threshold, value: float | int | None, baseline: float | int | None,
             *, has_baseline: bool, paired: PairedValues | None = None,
             rules: Rules = RULES) -> ThresholdResult:
    """Judge one threshold. ``has_baseline`` says whether a baseline was run at all; ``paired``
    holds the metric's matched per-unit values (required by a change bound with a baseline)."""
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
    if paired is None:
        raise ConfigError(f"change bound {t.describe()} needs paired per-episode or per-frame values of "
                          f"{t.metric} from both arms, and none were reported: a paired test is the only "
                          "verdict on a change; bound the value instead")
    if paired.binary and paired.aggregate == "mean" and t.relative is not None and t.absolute is None \
            and not rules.legacy:
        raise ConfigError(f"change bound {t.describe()}: a relative change bound on success outcomes has no "
                          "exact test here; bound the absolute difference (absolute = -0.15) instead")
    if paired.binary and paired.aggregate == "mean" and t.relative is None and not rules.legacy:
        return _binary_verdict(t, common, v, b, paired, rules)
    return _paired_verdict(t, common, v, b, paired, rules)


def _binary_verdict(t: Threshold, common: dict, v: float, b: float | None, paired: PairedValues,
                    rules: Rules) -> ThresholdResult:
    """A change bound on success outcomes: a non-inferiority test of the paired difference at the
    bound's margin, exact for a fixed design (ilgate.noninferiority), anytime-valid for a
    sequential one (ilgate.sequential). It depends on the counts, never on the seeds' order."""
    assert t.absolute is not None  # evaluate() sent relative bounds elsewhere
    higher = t.direction == Direction.HIGHER_IS_BETTER
    cand = [float(x > 0.5) for x in paired.candidate]
    base = [float(x > 0.5) for x in paired.baseline]
    if not higher:
        cand, base = base, cand  # "lower is better": the gain is baseline - candidate
    n = len(cand)
    only_c = sum(1 for x, y in zip(cand, base, strict=True) if x > y)
    only_b = sum(1 for x, y in zip(cand, base, strict=True) if y > x)
    required = t.absolute if higher else -t.absolute
    alpha = rules.level
    gain = (only_c - only_b) / n
    if required <= -1.0 or required >= 1.0:  # every difference is in [-1, 1]
        ok, p, lower, test = required <= -1.0, 0.0 if required <= -1.0 else 1.0, -1.0, "no test needed"
    elif paired.design == "sequential":
        bet = sequential.betting_test(cand, base, required, alpha)
        ok, p, test = bet.passed, bet.p_value, bet.method
        lower = sequential.betting_lower_bound(cand, base, alpha)
    else:
        ni = noninferiority.test(only_c, only_b, n, required, alpha)
        ok, p, lower, test = ni.passed, ni.p_value, ni.lower, ni.method
    test = f"{test} on {n} {paired.unit}s ({only_c} candidate-only, {only_b} baseline-only)"
    reason = "" if ok else (f"{t.metric}: paired gain {gain:+.4g} (signed so higher is better); "
                            f"non-inferiority at {required:+.4g} not shown: p = {p:.3g} > alpha "
                            f"{alpha:.3g}, one-sided {1 - alpha:.3g} lower bound {lower:+.4g} ({test}) "
                            f"violates {t.describe()}")
    change = v - b if b is not None else None
    relative = change / abs(b) if change is not None and b else None
    return ThresholdResult(**common, change=change, relative_change=relative, test=test, pairs=n,
                           unit=paired.unit, gain=gain, gain_lower=lower,
                           required=required, p_value=p, alpha=alpha,
                           detectable=detectable_difference(n, sd=1.0),
                           verdict=Verdict.PASS if ok else Verdict.FAIL, reason=reason)


_TOLERANCE = 1e-12  # a bootstrap mean of identical differences may miss them by an ulp
# The percentile bootstrap under-covers at the sizes the gates use (benchmarks/bench_decisions.py:
# a nominal one-sided 95 % bound covered 0.912-0.938 at 20-200 pairs), so a continuous change bound
# of stated level alpha is computed at a nominal alpha / 2, which brings its measured level under alpha.
BOOTSTRAP_SHARE = 0.5


def _paired_verdict(t: Threshold, common: dict, v: float, b: float | None,
                    paired: PairedValues, rules: Rules = RULES) -> ThresholdResult:
    higher = t.direction == Direction.HIGHER_IS_BETTER
    # The bound is on the metric: a sum scales with n.
    scale = len(paired.keys) if paired.aggregate == "sum" else 1
    margin = rel_margin = None
    if not rules.legacy:  # the report's p-value: of "the gain is below what the bound requires"
        if t.absolute is not None:
            margin = (t.absolute if higher else -t.absolute) / scale
        elif t.relative is not None:
            rel_margin = t.relative if higher else -t.relative
    d = paired_difference(paired.candidate, paired.baseline, higher_is_better=higher,
                          binary=paired.binary, relative=t.relative is not None,
                          confidence=1 - rules.level * (1.0 if rules.legacy else BOOTSTRAP_SHARE),
                          ordered=not rules.legacy, margin=margin,
                          relative_margin=rel_margin)
    gain, lower = d.mean * scale, d.lower * scale
    checks, required, rel_required, why = [], None, None, []
    if t.absolute is not None:
        required = t.absolute if higher else -t.absolute
        checks.append(lower >= required - _TOLERANCE)
        if not checks[-1]:
            why.append(f"lower bound {lower:+.4g} < {required:+.4g}")
    if t.relative is not None:
        need = rel_required = t.relative if higher else -t.relative
        if d.relative_lower is None:
            # Relative change from a zero baseline (in the data, or in 5 % or more of the
            # resamples) is unbounded: only "no worse than zero" can pass.
            ok = lower >= -_TOLERANCE
            rel_why = ("baseline mean is 0 (or often 0 when resampled), so only a gain >= 0 passes; lower "
                       f"bound {lower:+.4g}")
        else:
            ok = d.relative_lower >= need - _TOLERANCE
            rel_why = f"relative lower bound {d.relative_lower:+.4g} < {need:+.4g}"
        checks.append(ok)
        if not ok:
            why.append(rel_why)
    ok = all(checks)
    sd = 1.0 if paired.binary else d.sd  # binary: the worst-case spread of a -1/0/+1 difference
    detectable = detectable_difference(d.n, sd=sd) * scale
    test = f"{d.test} on {d.n} {paired.unit}s"
    p_text = ("" if d.p_value is None else f", exact McNemar p = {d.p_value:.3g}" if rules.legacy
              else f", bootstrap p = {d.p_value:.3g}")
    reason = "" if ok else (f"{t.metric}: paired gain {gain:+.4g} (signed so higher is better), one-sided "
                            f"{(1 - rules.level) * 100:.4g} % {'; '.join(why)} ({test}{p_text}) violates "
                            f"{t.describe()}")
    change = v - b if b is not None else None
    relative = change / abs(b) if change is not None and b else None
    return ThresholdResult(**common, change=change, relative_change=relative, test=test, pairs=d.n,
                           unit=paired.unit, gain=gain, gain_lower=lower, relative_gain=d.relative_mean,
                           relative_gain_lower=d.relative_lower, required=required,
                           relative_required=rel_required, p_value=d.p_value, alpha=rules.level,
                           detectable=detectable, verdict=Verdict.PASS if ok else Verdict.FAIL, reason=reason)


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
    paired: dict[str, PairedValues] = Field(
        default_factory=dict, description="metric -> both arms' values on the matched episodes / frames "
                                          "(what change bounds are tested on; empty without a baseline)")
    details: dict[str, Any] = Field(
        default_factory=dict, description="structured data for the report's plots"
    )
    artifacts: list[ArtifactRef] = Field(default_factory=list)
    evidence: dict[str, str] = Field(default_factory=dict,
                                     description="promotion-checklist item id -> evidence line")

    @property
    def failed(self) -> list[ThresholdResult]:
        return [t for t in self.thresholds if t.verdict == Verdict.FAIL]

    @property
    def not_evaluated(self) -> list[ThresholdResult]:
        return [t for t in self.thresholds if t.verdict == Verdict.NOT_EVALUATED]
