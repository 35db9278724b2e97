"""Anytime-valid bounds: what lets a gate look after every batch and stop when the answer is known.

A fixed-design interval (Wilson, the exact paired test) holds at the one sample size chosen in
advance; computing it after every batch and stopping when it passes raises the error rate
(peeking). A *confidence sequence* holds at every sample size at once: with probability at least
``1 - alpha`` it covers the true value at every n simultaneously, so it may be read after every
batch and the rollouts stopped at any moment (Ville's inequality for a nonnegative
supermartingale). Two are used:

- **success rate** (a Bernoulli mean): Robbins' beta-binomial mixture. With a Beta(a, b) mixture
  over the success probability, ``K_n(p) = B(a + k, b + n - k) / (B(a, b) p^k (1 - p)^(n - k))``
  is a nonnegative martingale under p, so ``{p : K_n(p) < 1/alpha}`` is a confidence sequence; it
  is an interval (the binomial likelihood is log-concave in p) and the running intersection
  keeps it valid. Its lower end is what a sequential simulation gate reports as
  ``success_rate.ci_low``.
- **paired change** (a mean in [-1, 1]: candidate minus baseline per seed): testing by betting
  (Waudby-Smith & Ramdas, "Estimating means of bounded random variables by betting", JRSS-B
  86:1-27, 2024). The wealth ``K_n = prod_i (1 + lambda_i (D_i - delta0))`` with bets
  ``lambda_i`` fixed before ``D_i`` is seen (aGRAPA, their §B.3) and kept in
  ``[0, c / (1 + delta0)]`` is a nonnegative supermartingale when the mean is <= delta0, so
  ``K_n >= 1/alpha`` at any n rejects "the candidate is worse than the margin" at level alpha;
  the mirrored wealth rejects "it is at least as good as the margin" (stop early, fail). The
  anytime-valid p-value is ``1 / max_n K_n``.

Seeds are consumed in their (ascending, pre-registered) order, so the order the bound sees is
fixed before any outcome is; unlike the fixed design's test it is a function of that order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ilgate.statistics import bisect

PRIOR = (1.0, 1.0)  # Beta(a, b) mixture of the success-rate bound: uniform
BET_CAP = 0.75  # fraction of the largest safe bet (c in [0, 1)): keeps wealth away from zero
_TOL = 1e-10


# ---- success rate: beta-binomial mixture ------------------------------------------------------
def _log_mixture(k: int, n: int, p: float) -> float:
    """log K_n(p), the mixture martingale after k successes in n."""
    from scipy.special import betaln, xlogy  # here, not at the top: start-up time (ilgate.statistics)

    a, b = PRIOR
    return float(betaln(a + k, b + n - k) - betaln(a, b) - xlogy(k, p) - xlogy(n - k, 1.0 - p))


def _solve(k: int, n: int, alpha: float, lo: float, hi: float, rising: bool) -> float:
    """Where log K_n(p) crosses log(1/alpha) in [lo, hi] (bisection)."""
    level = math.log(1.0 / alpha)
    # mid is outside the sequence when K_n(mid) >= 1 / alpha. Below the estimate K falls as p
    # rises; above it K rises with p.
    lo, hi = bisect(lambda p: (_log_mixture(k, n, p) >= level) != rising, lo, hi, _TOL)
    return (lo + hi) / 2


def mixture_interval(k: int, n: int, alpha: float) -> tuple[float, float]:
    """The (1 - alpha) confidence-sequence interval of a success rate after k of n (no running
    intersection: see :func:`success_sequence`)."""
    if n < 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= successes <= episodes, got {k} of {n}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    if n == 0:
        return 0.0, 1.0
    level = math.log(1.0 / alpha)
    est = k / n
    low = 0.0 if k == 0 or _log_mixture(k, n, _TOL) < level else _solve(k, n, alpha, _TOL, est, rising=False)
    high = (
        1.0
        if k == n or _log_mixture(k, n, 1.0 - _TOL) < level
        else _solve(k, n, alpha, est, 1.0 - _TOL, rising=True)
    )
    return low, high


def success_sequence(outcomes: Sequence[bool], alpha: float) -> tuple[float, float]:
    """The running intersection of :func:`mixture_interval` over every prefix: the interval after
    the last outcome that every earlier look also allowed (vectorised over the prefixes)."""
    from scipy.special import betaln, xlogy  # here, not at the top: start-up time

    x = np.asarray(outcomes, dtype=bool)
    if x.size == 0:
        return 0.0, 1.0
    n = np.arange(1, x.size + 1, dtype=float)  # (T,)
    k = np.cumsum(x).astype(float)  # (T,)
    a, b = PRIOR
    level = math.log(1.0 / alpha)
    const = betaln(a + k, b + n - k) - betaln(a, b)  # (T,)

    def outside(p: np.ndarray) -> np.ndarray:  # log K_n(p) >= log(1 / alpha), per prefix
        return const - xlogy(k, p) - xlogy(n - k, 1.0 - p) >= level

    est = k / n
    # Lower ends: in (0, est], K falls as p rises; bisect where it crosses the level.
    lo, hi = np.full_like(est, _TOL), np.maximum(est, _TOL)
    has_low = (k > 0) & outside(lo)
    for _ in range(60):
        mid = (lo + hi) / 2
        out = outside(mid)
        lo, hi = np.where(out, mid, lo), np.where(out, hi, mid)
    lows = np.where(has_low, (lo + hi) / 2, 0.0)
    lo, hi = np.minimum(est, 1.0 - _TOL), np.full_like(est, 1.0 - _TOL)
    has_high = (k < n) & outside(hi)
    for _ in range(60):
        mid = (lo + hi) / 2
        out = outside(mid)
        lo, hi = np.where(out, lo, mid), np.where(out, mid, hi)
    highs = np.where(has_high, (lo + hi) / 2, 1.0)
    low, high = float(lows.max()), float(highs.min())
    return low, max(high, low)


# ---- paired change: testing by betting --------------------------------------------------------
@dataclass(frozen=True)
class BettingTest:
    """The anytime-valid test of ``mean(D) > delta0`` on paired differences D in [-1, 1]."""

    n: int
    delta0: float
    alpha: float
    wealth: float  # max over looks of K_n (for "mean > delta0")
    wealth_against: float  # max over looks of the mirrored wealth (for "mean < delta0")
    p_value: float  # anytime-valid: 1 / wealth, capped at 1
    passed: bool  # mean > delta0 shown at level alpha at some look
    failed: bool  # mean < delta0 shown at level alpha at some look
    method: str


def _wealth(d: np.ndarray, delta0: float, sign: int) -> float:
    """max_n prod_i (1 + lambda_i * sign * (d_i - delta0)) with predictable aGRAPA bets."""
    x = sign * (d - delta0)  # (n,) the bettor's payoff per unit bet
    worst = 1.0 + delta0 if sign > 0 else 1.0 - delta0  # largest loss per unit bet (d = -1 or +1)
    cap = BET_CAP / worst
    log_k, best, total, total_sq = 0.0, 0.0, 0.0, 0.0
    for i, xi in enumerate(x):
        # Bet from what was seen before xi: the running mean and second moment of the payoff,
        # shrunk towards no edge by one pseudo-observation so the first bets are cautious.
        mean = total / (i + 1)
        var = max((total_sq / (i + 1)) - mean * mean, 0.0)
        lam = 0.0 if mean <= 0 else min(cap, mean / (var + mean * mean + _TOL))
        log_k += math.log1p(lam * xi)
        best = max(best, log_k)
        total += xi
        total_sq += xi * xi
    return math.exp(best)


def betting_test(
    candidate: Sequence[float], baseline: Sequence[float], delta0: float, alpha: float
) -> BettingTest:
    """Anytime-valid test of candidate - baseline > delta0 over the pairs in the given order."""
    cand = np.asarray(candidate, dtype=float)
    base = np.asarray(baseline, dtype=float)
    if cand.shape != base.shape or cand.ndim != 1 or cand.size == 0:
        raise ValueError(
            f"paired data must be two equal-length non-empty sequences, got {cand.shape} and {base.shape}"
        )
    d = cand - base  # (n,)
    if np.any(np.abs(d) > 1.0 + _TOL):
        raise ValueError("betting on a paired difference needs values in [0, 1] per arm (|difference| <= 1)")
    if not -1.0 < delta0 < 1.0:
        raise ValueError(f"delta0 must be in (-1, 1), got {delta0}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    up = _wealth(d, delta0, +1)
    down = _wealth(d, delta0, -1)
    return BettingTest(
        n=int(d.size),
        delta0=delta0,
        alpha=alpha,
        wealth=up,
        wealth_against=down,
        p_value=min(1.0, 1.0 / up),
        passed=up >= 1.0 / alpha,
        failed=down >= 1.0 / alpha,
        method=f"anytime-valid test by betting (aGRAPA, cap {BET_CAP}), one-sided {1 - alpha:.3g}",
    )


def betting_lower_bound(
    candidate: Sequence[float], baseline: Sequence[float], alpha: float, tol: float = 1e-4
) -> float:
    """The anytime-valid lower bound of the paired mean: the largest delta0 the test rejects
    (bisection: a smaller margin is easier to beat)."""
    lo, hi = -1.0 + tol, float(np.mean(np.asarray(candidate, float) - np.asarray(baseline, float)))
    if hi <= lo or not betting_test(candidate, baseline, lo, alpha).passed:
        return -1.0
    return bisect(lambda delta0: betting_test(candidate, baseline, delta0, alpha).passed, lo, hi, tol)[0]
