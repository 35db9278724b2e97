"""Anytime-valid bounds (ilgate.sequential): a closed form, and coverage by simulation when
the bound is read after every outcome (small and seeded)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import betaln, xlogy

from ilgate import sequential as sq


def test_all_successes_have_a_closed_form():
    # k = n: K_n(p) = 1 / ((n + 1) p^n) under the uniform mixture, so the lower end is
    # (alpha / (n + 1)) ** (1 / n).
    for n in (5, 9, 20):
        low, high = sq.mixture_interval(n, n, 0.025)
        assert low == pytest.approx((0.025 / (n + 1)) ** (1 / n), abs=1e-8) and high == 1.0


def test_the_success_sequence_covers_when_read_after_every_episode():
    # p leaves the sequence at n exactly when the mixture martingale K_n(p) >= 1 / alpha (the
    # interval's ends are where it crosses: checked first), so coverage under peeking after every
    # episode is P(max_n K_n(p) < 1 / alpha), simulated here with the martingale in closed form.
    alpha = 0.05
    for k, n in [(3, 10), (14, 20), (40, 41)]:
        for end in sq.mixture_interval(k, n, alpha):
            if 0.0 < end < 1.0:
                assert sq._log_mixture(k, n, end) == pytest.approx(math.log(1 / alpha), abs=1e-6)
    rng = np.random.default_rng(0)
    runs, n = 2000, 60
    for p in (0.5, 0.8):
        x = rng.random((runs, n)) < p  # (runs, n)
        k = np.cumsum(x, axis=1)  # (runs, n)
        i = np.arange(1, n + 1)[None, :]
        log_k = betaln(1 + k, 1 + i - k) - xlogy(k, p) - xlogy(i - k, 1 - p)  # Beta(1, 1): betaln(1, 1) = 0
        missed = (log_k >= math.log(1 / alpha)).any(axis=1)
        assert missed.mean() <= alpha + 3 * math.sqrt(alpha * (1 - alpha) / runs)
        assert missed.mean() > 0  # the bound is not vacuous: it does miss, at most alpha of the time


def test_betting_holds_its_level_at_the_margin_under_peeking():
    # Paired outcomes whose true difference is exactly the margin -0.1 (discordance 0.3): the test
    # of "difference > -0.1", read after every pair, passes at most alpha of the time.
    rng = np.random.default_rng(1)
    alpha, runs, n, margin = 0.05, 300, 80, -0.1
    q12, q21 = (0.3 + margin) / 2, (0.3 - margin) / 2
    passed = 0
    for _ in range(runs):
        u = rng.random(n)
        cand = np.where(u < q12, 1.0, np.where(u < q12 + q21, 0.0, 1.0))
        base = np.where(u < q12, 0.0, np.where(u < q12 + q21, 1.0, 1.0))
        passed += sq.betting_test(cand, base, margin, alpha).passed  # wealth is the max over every look
    assert passed / runs <= alpha + 3 * math.sqrt(alpha * (1 - alpha) / runs)


def test_betting_decides_a_clear_case_both_ways():
    good = sq.betting_test([1.0] * 40, [1.0] * 30 + [0.0] * 10, -0.1, 0.05)
    assert good.passed and not good.failed and good.p_value < 0.05
    bad = sq.betting_test([0.0] * 40, [1.0] * 40, -0.1, 0.05)
    assert bad.failed and not bad.passed
    assert sq.betting_lower_bound([1.0] * 40, [1.0] * 30 + [0.0] * 10, 0.05) < 0.25


def test_running_intersection_never_widens():
    outcomes = [True] * 12 + [False] * 3
    low, high = sq.success_sequence(outcomes, 0.025)
    assert low >= sq.mixture_interval(12, 12, 0.025)[0] - 1e-8 and high <= 1.0


def test_the_vectorised_sequence_is_the_running_intersection():
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.random(40) < 0.7
        low, high, k = 0.0, 1.0, 0
        for n, v in enumerate(x, 1):
            k += bool(v)
            lo, hi = sq.mixture_interval(k, n, 0.025)
            low, high = max(low, lo), min(high, hi)
        assert sq.success_sequence(x, 0.025) == pytest.approx((low, high), abs=1e-7)
