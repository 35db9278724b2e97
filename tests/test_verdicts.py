"""Thresholds: value bounds, change bounds as paired tests (absolute / relative, both directions),
no baseline, no paired data."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from ilgate import noninferiority
from ilgate.errors import ConfigError
from ilgate.verdicts import Direction, PairedValues, Rules, Threshold, Verdict, evaluate

HIGHER, LOWER = Direction.HIGHER_IS_BETTER, Direction.LOWER_IS_BETTER


def constant_pairs(value, baseline, n=20):
    """Every matched unit gives the same pair, so the paired bound is the point difference."""
    return PairedValues(unit="frame", keys=list(range(n)), candidate=[value] * n, baseline=[baseline] * n)


def judge(t: Threshold, value, baseline=None, has_baseline=True):
    paired = constant_pairs(value, baseline) if t.kind == "change" and baseline is not None else None
    return evaluate(t, value, baseline, has_baseline=has_baseline, paired=paired)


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


# ---- change bounds are paired tests ------------------------------------------------------------
def test_paired_success_known_table():
    # 20 matched seeds: 9 won only by the candidate, 1 only by the baseline, 10 by both; the point
    # gain is 8/20 = 0.4. The change bound is a non-inferiority test at its margin: exact
    # unconditional, Tango's statistic (its value checked against brute force in test_noninferiority).
    cand = [1.0] * 9 + [0.0] + [1.0] * 10
    base = [0.0] * 9 + [1.0] + [1.0] * 10
    paired = PairedValues(unit="episode", keys=list(range(20)), candidate=cand, baseline=base, binary=True)
    r = evaluate(Threshold(metric="success_rate", direction=HIGHER, absolute=0.0), 0.95, 0.55,
                 has_baseline=True, paired=paired)
    assert r.verdict == Verdict.PASS and r.alpha == 0.05
    assert r.p_value == pytest.approx(noninferiority.p_value(9, 1, 20, 0.0), abs=1e-15)
    assert r.p_value < 11 / 1024  # the unconditional test is less conservative than McNemar's conditional one
    assert r.pairs == 20 and r.unit == "episode" and r.gain == pytest.approx(0.4)
    assert 0.1 < r.gain_lower < 0.4 and r.required == 0.0
    assert "exact unconditional non-inferiority" in r.test and "20 episodes" in r.test
    assert "9 candidate-only, 1 baseline-only" in r.test
    assert r.detectable == pytest.approx((1.6448536 + 0.8416212) / 20 ** 0.5, abs=1e-6)  # worst-case spread
    # the same table asked to show a 30-point gain fails on the test at that margin, not the point estimate
    r = evaluate(Threshold(metric="success_rate", direction=HIGHER, absolute=0.3), 0.95, 0.55,
                 has_baseline=True, paired=paired)
    assert r.verdict == Verdict.FAIL and r.change == pytest.approx(0.4)
    assert r.p_value > 0.05 and "non-inferiority at +0.3 not shown" in r.reason and "lower bound" in r.reason
    # evaluator v1's reports are re-derived by their own rule: bootstrap + exact McNemar (superiority)
    legacy = evaluate(Threshold(metric="success_rate", direction=HIGHER, absolute=0.0), 0.95, 0.55,
                      has_baseline=True, paired=paired, rules=Rules(legacy=True))
    assert legacy.p_value == pytest.approx(11 / 1024, abs=1e-12) and "exact McNemar" in legacy.test


def test_the_success_verdict_does_not_depend_on_seed_order():
    # 8 candidate-only and 4 baseline-only seeds of 20 (the case: the bootstrap passed in 1
    # of 8 orders). Every order gives the same verdict, p-value and bound.
    cand = [1.0] * 8 + [0.0] * 4 + [1.0] * 6 + [0.0] * 2
    base = [0.0] * 8 + [1.0] * 4 + [1.0] * 6 + [0.0] * 2
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(8):
        order = rng.permutation(20)
        paired = PairedValues(unit="episode", keys=list(range(20)), candidate=[cand[i] for i in order],
                              baseline=[base[i] for i in order], binary=True)
        r = evaluate(Threshold(metric="sr", direction=HIGHER, absolute=-0.05), 0.7, 0.5, has_baseline=True,
                     paired=paired)
        seen.add((r.verdict, r.p_value, r.gain_lower))
    assert len(seen) == 1


def test_continuous_bounds_do_not_depend_on_order_either():
    rng = np.random.default_rng(1)
    base = rng.uniform(0.05, 0.15, 60)
    cand = base + rng.normal(0.002, 0.01, 60)
    results = set()
    for _ in range(4):
        order = rng.permutation(60)
        paired = PairedValues(unit="frame", keys=list(range(60)), candidate=cand[order].tolist(),
                              baseline=base[order].tolist())
        r = evaluate(Threshold(metric="e", direction=LOWER, absolute=0.005), float(cand.mean()),
                     float(base.mean()), has_baseline=True, paired=paired)
        results.add((r.verdict, r.gain_lower, r.p_value))
    assert len(results) == 1
    (verdict, lower, p), = results
    # the bootstrap p-value of "the gain is below the margin" agrees with the bound it sits beside (the
    # bound is computed at a nominal alpha / 2: verdicts.BOOTSTRAP_SHARE)
    assert p is not None and (verdict == Verdict.PASS) == (lower >= -0.005) == (p <= 0.025)


def test_attempts_divide_the_level():
    cand = [1.0] * 6 + [1.0] * 14
    base = [0.0] * 6 + [1.0] * 14
    paired = PairedValues(unit="episode", keys=list(range(20)), candidate=cand, baseline=base, binary=True)
    t = Threshold(metric="sr", direction=HIGHER, absolute=0.0)
    one = evaluate(t, 1.0, 0.7, has_baseline=True, paired=paired)
    three = evaluate(t, 1.0, 0.7, has_baseline=True, paired=paired, rules=Rules(attempts=3))
    assert one.alpha == 0.05 and three.alpha == pytest.approx(0.05 / 3)
    assert one.p_value == three.p_value and three.gain_lower < one.gain_lower
    assert one.verdict == Verdict.PASS and (three.verdict == Verdict.PASS) == (three.p_value <= 0.05 / 3)


def test_a_relative_bound_on_success_is_refused():
    paired = PairedValues(unit="episode", keys=[0, 1], candidate=[1.0, 0.0], baseline=[1.0, 1.0], binary=True)
    with pytest.raises(ConfigError, match="absolute"):
        evaluate(Threshold(metric="sr", direction=HIGHER, relative=-0.1), 0.5, 1.0, has_baseline=True,
                 paired=paired)


def test_point_estimates_within_the_bound_are_not_enough():
    # A 2-point drop (within -0.05) on 20 seeds with 4 discordant pairs: the paired lower bound
    # is far below -0.05, so the drop has not been shown to be small.
    cand = [1.0, 1.0, 0.0, 0.0] + [1.0] * 8 + [0.0] * 8
    base = [0.0, 0.0, 1.0, 1.0] + [1.0] * 8 + [0.0] * 8
    paired = PairedValues(unit="episode", keys=list(range(20)), candidate=cand, baseline=base, binary=True)
    r = evaluate(Threshold(metric="sr", direction=HIGHER, absolute=-0.05), 0.5, 0.5, has_baseline=True,
                 paired=paired)
    assert r.change == 0 and r.gain == 0
    assert r.verdict == Verdict.FAIL and r.gain_lower < -0.1


def test_lower_is_better_is_signed_as_a_gain():
    # Errors 0.02 lower on every frame: gain +0.02 >= -0.005 passes; the bound reads gain >= -absolute.
    r = judge(Threshold(metric="e", direction=LOWER, absolute=0.005), 0.08, 0.10)
    assert r.verdict == Verdict.PASS and r.gain == pytest.approx(0.02) and r.required == -0.005
    assert r.gain_lower == pytest.approx(0.02)


def test_relative_bound_resamples_the_baseline_too():
    rng = np.random.default_rng(0)
    base = rng.uniform(0.05, 0.15, 200)
    cand = base * 1.05 + rng.normal(0, 0.01, 200)  # 5 % worse, noisy
    paired = PairedValues(
        unit="frame", keys=list(range(200)), candidate=cand.tolist(), baseline=base.tolist()
    )
    r = evaluate(
        Threshold(metric="e", direction=LOWER, relative=0.10),
        float(cand.mean()),
        float(base.mean()),
        has_baseline=True,
        paired=paired,
    )
    assert r.verdict == Verdict.PASS and -0.10 < r.relative_gain_lower < r.relative_gain < 0
    assert r.relative_gain == pytest.approx(-(cand.mean() - base.mean()) / base.mean())
    r = evaluate(
        Threshold(metric="e", direction=LOWER, relative=0.04),
        float(cand.mean()),
        float(base.mean()),
        has_baseline=True,
        paired=paired,
    )
    assert r.verdict == Verdict.FAIL and "relative lower bound" in r.reason


def test_a_summed_metric_is_bounded_on_its_sum():
    # contact events per episode; the metric is their sum. The candidate adds 1 event in each of
    # 10 episodes: gain -10 on the metric's scale.
    paired = PairedValues(unit="episode", keys=list(range(10)), candidate=[1.0] * 10, baseline=[0.0] * 10,
                          aggregate="sum")
    r = evaluate(
        Threshold(metric="events", direction=LOWER, absolute=5), 10, 0, has_baseline=True, paired=paired
    )
    assert r.gain == pytest.approx(-10) and r.gain_lower == pytest.approx(-10) and r.verdict == Verdict.FAIL
    r = evaluate(
        Threshold(metric="events", direction=LOWER, absolute=10), 10, 0, has_baseline=True, paired=paired
    )
    assert r.verdict == Verdict.PASS


def test_change_bound_without_paired_data_is_a_config_error():
    with pytest.raises(ConfigError, match="needs paired per-episode or per-frame values of sr"):
        evaluate(Threshold(metric="sr", direction=HIGHER, absolute=0.0), 0.9, 0.8, has_baseline=True)
    # without a baseline nothing is compared, so nothing is missing
    r = evaluate(Threshold(metric="sr", direction=HIGHER, absolute=0.0), 0.9, None, has_baseline=False)
    assert r.verdict == Verdict.NOT_EVALUATED


def test_paired_values_must_match():
    with pytest.raises(ValidationError, match="one candidate and one baseline value per key"):
        PairedValues(unit="episode", keys=[1, 2], candidate=[1.0], baseline=[1.0, 0.0])
    with pytest.raises(ValidationError, match="finite"):
        PairedValues(unit="frame", keys=[1], candidate=[float("nan")], baseline=[0.0])


def test_threshold_result_is_self_describing():
    # gate check re-derives the verdict from what report.json holds: the record round-trips and
    # re-evaluating its paired data gives the same result.
    paired = constant_pairs(0.8, 0.84)
    t = Threshold(metric="m", direction=HIGHER, absolute=-0.05)
    r = evaluate(t, 0.8, 0.84, has_baseline=True, paired=paired)
    again = type(r).model_validate_json(r.model_dump_json())
    assert (
        again == r == evaluate(again.threshold, again.value, again.baseline, has_baseline=True, paired=paired)
    )
