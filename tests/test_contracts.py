"""Thresholds: value bounds, change bounds (absolute / relative, both directions), no baseline."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from ilgate.contracts import Direction, Threshold, Verdict, evaluate

HIGHER, LOWER = Direction.HIGHER_IS_BETTER, Direction.LOWER_IS_BETTER


def judge(t: Threshold, value, baseline=None, has_baseline=True):
    return evaluate(t, value, baseline, has_baseline=has_baseline)


@pytest.mark.parametrize("kw, value, verdict", [
    ({"lower": 0.5}, 0.5, Verdict.PASS),
    ({"lower": 0.5}, 0.49, Verdict.FAIL),
    ({"upper": 0.3}, 0.3, Verdict.PASS),
    ({"upper": 0.3}, 0.31, Verdict.FAIL),
    ({"lower": 0.1, "upper": 0.3}, 0.2, Verdict.PASS),
    ({"lower": 0.1, "upper": 0.3}, 0.05, Verdict.FAIL),
])
def test_value_bounds(kw, value, verdict):
    t = Threshold(metric="m", **kw)
    r = judge(t, value)
    assert t.kind == "value" and r.verdict == verdict
    assert (r.reason == "") == (verdict == Verdict.PASS)


def test_value_bound_needs_no_baseline():
    assert judge(Threshold(metric="m", lower=0.5), 0.7, has_baseline=False).verdict == Verdict.PASS


@pytest.mark.parametrize("direction, absolute, value, base, verdict", [
    (HIGHER, -0.05, 0.80, 0.84, Verdict.PASS),  # a 4-point drop is tolerated
    (HIGHER, -0.05, 0.78, 0.84, Verdict.FAIL),  # a 6-point drop is not
    (HIGHER, 0.0, 0.84, 0.84, Verdict.PASS),
    (HIGHER, 0.1, 0.90, 0.84, Verdict.FAIL),  # must improve by 10 points
    (LOWER, 0.01, 0.105, 0.10, Verdict.PASS),  # error may rise by 0.01
    (LOWER, 0.01, 0.12, 0.10, Verdict.FAIL),
    (LOWER, 0.0, 0.09, 0.10, Verdict.PASS),
])
def test_absolute_change(direction, absolute, value, base, verdict):
    t = Threshold(metric="m", direction=direction, absolute=absolute)
    r = judge(t, value, base)
    assert r.kind == "change" and r.verdict == verdict
    assert r.change == pytest.approx(value - base)


@pytest.mark.parametrize("direction, relative, value, base, verdict", [
    (LOWER, 0.10, 0.109, 0.10, Verdict.PASS),
    (LOWER, 0.10, 0.111, 0.10, Verdict.FAIL),
    (HIGHER, -0.10, 0.91, 1.0, Verdict.PASS),
    (HIGHER, -0.10, 0.89, 1.0, Verdict.FAIL),
    (HIGHER, 0.0, -0.9, -1.0, Verdict.PASS),  # relative change uses |baseline|
])
def test_relative_change(direction, relative, value, base, verdict):
    r = judge(Threshold(metric="m", direction=direction, relative=relative), value, base)
    assert r.verdict == verdict
    assert r.relative_change == pytest.approx((value - base) / abs(base))


def test_relative_change_from_zero():
    t = Threshold(metric="m", direction=LOWER, relative=0.1)
    assert judge(t, 0.0, 0.0).verdict == Verdict.PASS
    assert judge(t, 0.01, 0.0).verdict == Verdict.FAIL
    assert judge(t, 0.01, 0.0).relative_change is None


def test_absolute_and_relative_must_both_hold():
    t = Threshold(metric="m", direction=LOWER, absolute=0.05, relative=0.10)
    assert judge(t, 0.105, 0.10).verdict == Verdict.PASS
    assert judge(t, 0.12, 0.10).verdict == Verdict.FAIL  # absolute ok (0.02), relative 20 % not


def test_change_without_baseline_is_not_evaluated():
    r = judge(Threshold(metric="m", direction=HIGHER, absolute=0.0), 0.9, None, has_baseline=False)
    assert r.verdict == Verdict.NOT_EVALUATED and "no baseline" in r.reason


def test_missing_value_fails():
    assert judge(Threshold(metric="m", lower=0.0), None).verdict == Verdict.FAIL
    assert judge(Threshold(metric="m", lower=0.0), float("nan")).verdict == Verdict.FAIL


@pytest.mark.parametrize("kw, message", [
    ({}, "either a value bound"),
    ({"lower": 0.1, "direction": "higher_is_better", "absolute": 0}, "either a value bound"),
    ({"absolute": 0.1}, "needs a direction"),
    ({"direction": "higher_is_better"}, "needs absolute and/or relative"),
    ({"lower": 0.5, "upper": 0.1}, "lower > upper, got 0.5 and 0.1"),
    ({"direction": "sideways", "absolute": 0}, "direction"),
])
def test_invalid_thresholds_say_why(kw, message):
    with pytest.raises(ValidationError, match=message):
        Threshold(metric="m", **kw)


def test_describe():
    assert Threshold(metric="sr", lower=0.5).describe() == "sr >= 0.5"
    assert Threshold(metric="e", lower=0.1, upper=0.3).describe() == "0.1 <= e <= 0.3"
    assert (Threshold(metric="sr", direction=HIGHER, absolute=-0.05).describe()
            == "sr - baseline >= -0.05")
    assert (Threshold(metric="e", direction=LOWER, relative=0.1).describe()
            == "(e - baseline) / |baseline| <= 0.1")
