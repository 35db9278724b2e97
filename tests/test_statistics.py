"""The statistics a promotion rests on, checked against values computed by hand."""

from __future__ import annotations

import math

import pytest

from ilgate.statistics import (
    bound_probability,
    detectable_difference,
    episodes_for,
    exact_interval,
    mcnemar_exact,
    paired_difference,
    t_interval,
    wilson,
)


def test_wilson_known_values():
    lo, hi = wilson(7, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.3968, 0.8922)
    assert wilson(0, 0) == (0.0, 1.0)
    lo, hi = wilson(20, 20)
    assert hi == 1.0 and round(lo, 4) == 0.8389


def test_mcnemar_exact_known_table():
    # 10 discordant pairs: the candidate won 9, the baseline 1. P(B >= 9 | B ~ Bin(10, 1/2)) = 11/1024.
    cand = [True] * 9 + [False] + [True] * 5
    base = [False] * 9 + [True] + [True] * 5
    assert mcnemar_exact(cand, base) == pytest.approx(11 / 1024, abs=1e-12)
    assert mcnemar_exact(base, cand) == pytest.approx(1 - 1 / 1024, abs=1e-12)  # P(B >= 1)
    assert mcnemar_exact([True, False], [True, False]) == 1.0  # no discordant pair


def test_paired_difference_bound_and_sign():
    cand = [1] * 9 + [0] + [1] * 10
    base = [0] * 9 + [1] + [1] * 10
    d = paired_difference(cand, base, binary=True)
    assert d.n == 20 and d.mean == pytest.approx(0.4)
    assert 0.15 < d.lower < 0.4 and d.p_value == pytest.approx(11 / 1024)
    # lower_is_better flips the sign: an error 0.1 smaller is a gain of 0.1
    e = paired_difference([0.2, 0.2, 0.2], [0.3, 0.3, 0.3], higher_is_better=False)
    assert e.mean == pytest.approx(0.1) and e.lower == pytest.approx(0.1)
    # deterministic: the bound is part of a hashed report
    assert paired_difference(cand, base).lower == paired_difference(cand, base).lower
    with pytest.raises(ValueError, match="equal-length"):
        paired_difference([1, 0], [1])
    with pytest.raises(ValueError, match="empty"):
        paired_difference([], [])


def test_t_interval_three_seeds():
    mean, lo, hi = t_interval([0.5, 0.6, 0.7])
    half = 4.302652729911275 * 0.1 / math.sqrt(3)  # t(0.975, df=2) * s / sqrt(n)
    assert mean == pytest.approx(0.6) and lo == pytest.approx(0.6 - half) and hi == pytest.approx(0.6 + half)
    # 2.2x wider than the normal interval at 3 seeds
    assert (hi - lo) / (2 * 1.96 * 0.1 / math.sqrt(3)) == pytest.approx(2.195, abs=0.01)
    assert t_interval([0.4]) == (0.4, 0.4, 0.4)


def test_episodes_for_gives_the_power_asked():
    # The power is saw-toothed: it first reaches 80 % and then dips below it again a few episodes
    # later, so the size is the n from which it stays, checked up to the cap (twice the first n).
    n = episodes_for(0.9, 0.97, 0.8)
    assert n == 114
    first = next(m for m in range(1, n + 1) if bound_probability(m, 0.97, 0.9) >= 0.8)
    assert first < n and any(bound_probability(m, 0.97, 0.9) < 0.8 for m in range(first, n))
    assert all(bound_probability(m, 0.97, 0.9) >= 0.8 for m in range(n, 2 * first + 1))
    with pytest.raises(ValueError, match="target must be in"):
        episodes_for(1.0, 0.97)
    with pytest.raises(ValueError, match="expect must exceed target"):
        episodes_for(0.9, 0.85)


def test_the_exact_bound_holds_its_level_at_every_size():
    # Clopper-Pearson's lower bound >= 0.5 passes a policy of true success 0.5 at most 2.5 % of the
    # time at every n (Wilson's does not: 6.25 % at n = 4, where 4/4 gives a Wilson bound of 0.51).
    from scipy.stats import beta, binom
    assert max(bound_probability(n, 0.5, 0.5) for n in range(1, 201)) <= 0.025
    assert binom.sf(3, 4, 0.5) == 0.0625 and wilson(4, 4)[0] > 0.5 > exact_interval(4, 4)[0]
    lo, hi = exact_interval(39, 60)
    assert lo == pytest.approx(beta.ppf(0.025, 39, 22)) and hi == pytest.approx(beta.ppf(0.975, 40, 21))
    assert exact_interval(0, 10)[0] == 0.0 and exact_interval(10, 10)[1] == 1.0


def test_point_estimate_bound_is_lax_and_ci_low_bound_is_not():
    # The figures: success_rate >= 0.5 over 20 episodes passes a 0.35 policy about a
    # quarter of the time... (k >= 10 of 20). A bound on the Wilson lower bound does not.
    from scipy.stats import binom
    assert 0.1 < binom.sf(9, 20, 0.35) < 0.3
    assert bound_probability(20, 0.35, 0.5) < 1e-3


def test_detectable_difference_shrinks_with_episodes():
    assert detectable_difference(100) == pytest.approx((1.6448536 + 0.8416212) / 10, abs=1e-6)
    assert detectable_difference(400) < detectable_difference(100)


def test_a_baseline_that_is_often_zero_when_resampled_has_no_relative_bound():
    # Contact events per episode: the baseline had one event in one episode of 20, so about a
    # third of the resamples have a zero baseline and the relative change is unbounded below.
    base = [0.0] * 19 + [1.0]
    cand = [0.0] * 18 + [1.0, 1.0]
    d = paired_difference(cand, base, higher_is_better=False, relative=True)
    assert d.relative_mean == pytest.approx(-1.0) and d.relative_lower is None
    assert math.isfinite(d.lower)
    # A baseline that is rarely zero keeps its bound, finite.
    d = paired_difference([2.0] * 20, [1.0] * 10 + [2.0] * 10, higher_is_better=False, relative=True)
    assert d.relative_lower is not None and math.isfinite(d.relative_lower)


def test_the_change_bound_falls_back_to_no_worse_than_zero():
    from ilgate.verdicts import Direction, PairedValues, Threshold, evaluate

    t = Threshold(metric="contact_force_events", direction=Direction.LOWER_IS_BETTER, relative=0.5)
    worse = PairedValues(unit="episode", keys=list(range(20)), candidate=[0.0] * 18 + [1.0, 1.0],
                         baseline=[0.0] * 19 + [1.0], aggregate="sum")
    r = evaluate(t, 2, 1, has_baseline=True, paired=worse)
    assert str(r.verdict) == "fail" and r.relative_gain_lower is None
    assert "baseline mean is 0 (or often 0 when resampled)" in r.reason
