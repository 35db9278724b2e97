"""A change bound on success, as a test: non-inferiority of paired proportions.

Candidate and baseline run on the same seeds, so each seed is a pair of outcomes; only the
discordant seeds carry information: ``b`` where only the candidate succeeded, ``c`` where only
the baseline did, ``n`` pairs in all. The change bound ``success_rate - baseline >= delta0``
(``delta0 = -0.05``: at most five points worse) is the one-sided hypothesis test

    H0: p_candidate - p_baseline <= delta0   against   H1: p_candidate - p_baseline > delta0

and it passes when H0 is rejected at level ``alpha``. The statistic is Tango's score statistic
(T. Tango, "Equivalence test and confidence interval for the difference in proportions for the
paired-sample design", Statistics in Medicine 17:891-908, 1998): the paired difference over its
standard error under H0, with the nuisance parameter (the baseline-only probability) at its
maximum likelihood estimate restricted to H0. Its normal approximation is not a level-alpha test
at the sizes a gate runs (20-100 pairs), so the p-value here is **exact unconditional**: the
largest probability, over every nuisance value H0 allows (a grid of ``GRID`` points), of a
statistic at least as extreme as the one observed, computed by enumerating every outcome table
(Suissa & Shuster, Biometrics 41:1985, for McNemar's statistic; the same construction with
Tango's). A test of that form cannot exceed its level at any nuisance value on the grid, whatever
the size, which :mod:`benchmarks.bench_decisions` checks on a finer grid.

The one-sided lower confidence bound is the inversion: the largest ``delta0`` the data reject.
It depends on the counts only, never on the order of the seeds.

:func:`pairs_for` sizes the test: the pairs from which an equal candidate (or one with a given
true gain) passes with a given power *at every larger n up to a cap* (the power of an exact test
is saw-toothed in n, so the first n that reaches it is not enough).

Plain numpy and scipy.special on small arrays; scipy is imported where it is used, as in
:mod:`ilgate.statistics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ilgate.statistics import bisect

GRID = 501  # nuisance values the supremum is taken over (endpoints included)
EXACT_LIMIT = 300  # pairs above which the normal approximation is used (it is accurate there)
ALPHA = 0.05  # one-sided level of a change bound
SIZING_CAP = 300  # `pairs_for` looks no further
_TIE = 1e-9  # statistics this close are the same statistic (floating-point ties)


@dataclass(frozen=True)
class NonInferiority:
    """The test of ``p_candidate - p_baseline > delta0`` on paired outcomes."""

    n: int
    b: int  # pairs only the candidate succeeded on
    c: int  # pairs only the baseline succeeded on
    delta0: float  # the margin the bound requires (e.g. -0.05)
    difference: float  # (b - c) / n
    statistic: float  # Tango's score statistic at delta0
    p_value: float  # exact unconditional (asymptotic above EXACT_LIMIT pairs)
    lower: float  # one-sided (1 - alpha) lower confidence bound of the difference
    alpha: float
    method: str

    @property
    def passed(self) -> bool:
        return self.p_value <= self.alpha


def tango_statistic(b: np.ndarray | int, c: np.ndarray | int, n: int, delta0: float) -> np.ndarray:
    """Tango's score statistic for H0: difference = delta0 (arrays broadcast; 0 where undefined)."""
    b_ = np.asarray(b, dtype=float)
    c_ = np.asarray(c, dtype=float)
    # Restricted MLE of the baseline-only probability q21 under q12 - q21 = delta0 (Tango 1998, eq. 5).
    a = 2.0 * n
    bb = -b_ - c_ + (2.0 * n - b_ + c_) * delta0
    cc = -c_ * delta0 * (1.0 - delta0)
    q21 = (np.sqrt(np.maximum(bb * bb - 4.0 * a * cc, 0.0)) - bb) / (2.0 * a)
    var = n * (2.0 * q21 + delta0 * (1.0 - delta0))
    num = b_ - c_ - n * delta0
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(var > 0, num / np.sqrt(np.where(var > 0, var, 1.0)), 0.0)
    return z


@lru_cache(maxsize=64)
def _cells(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every outcome table of n pairs as (b, c) and its log multinomial coefficient."""
    from scipy.special import gammaln  # here: see the module docstring

    b, c = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = b + c <= n
    b, c = b[keep], c[keep]  # (cells,)
    logcoef = gammaln(n + 1) - gammaln(b + 1) - gammaln(c + 1) - gammaln(n - b - c + 1)
    return b, c, logcoef


def _nuisance(delta0: float, points: int = GRID) -> np.ndarray:
    """The baseline-only probabilities H0's boundary allows: q21 >= 0, q12 = q21 + delta0 >= 0,
    q12 + q21 <= 1."""
    lo = max(0.0, -delta0)
    hi = (1.0 - delta0) / 2.0
    return np.linspace(lo, hi, points)


def _pmf(n: int, delta0: float, theta: np.ndarray) -> np.ndarray:
    """(G, cells): the probability of each table under each nuisance value on H0's boundary."""
    from scipy.special import xlogy  # here: see the module docstring

    b, c, logcoef = _cells(n)
    q21 = theta[:, None]  # (G, 1)
    q12 = np.clip(q21 + delta0, 0.0, 1.0)
    rest = np.clip(1.0 - q12 - q21, 0.0, 1.0)
    logp = (
        logcoef[None, :] + xlogy(b[None, :], q12) + xlogy(c[None, :], q21) + xlogy((n - b - c)[None, :], rest)
    )
    return np.exp(logp)  # (G, cells)


_ROWS = 32  # nuisance values evaluated at once: bounds memory at (32, cells) per block


@lru_cache(maxsize=256)
def p_value_table(n: int, delta0: float, points: int = GRID) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every table's exact p-value at once: (b, c, p), for the decision-accuracy benchmark and
    the sizing. ``p`` is the supremum over the nuisance grid of P(statistic >= the table's)."""
    b, c, _ = _cells(n)
    z = tango_statistic(b, c, n, delta0)  # (cells,)
    order = np.argsort(-z, kind="stable")
    zs = z[order]
    # A tie group's tail is the sum through its last member: the last k with zs[k] >= zs[j] - tie.
    last = np.searchsorted(-zs, -zs + _TIE, side="right") - 1  # (cells,)
    theta = _nuisance(delta0, points)
    sup = np.zeros(len(zs))
    for start in range(0, len(theta), _ROWS):
        pmf = _pmf(n, delta0, theta[start : start + _ROWS])[:, order]  # (rows, cells) sorted by statistic
        tail = np.cumsum(pmf, axis=1)  # (rows, cells): P(statistic >= zs[j]) once ties are merged
        sup = np.maximum(sup, tail[:, last].max(axis=0))
    p = np.empty_like(sup)
    p[order] = np.minimum(sup, 1.0)
    return b, c, p


def _exact_p(b: int, c: int, n: int, delta0: float) -> float:
    z_obs = float(tango_statistic(b, c, n, delta0))
    cb, cc, _ = _cells(n)
    z = tango_statistic(cb, cc, n, delta0)
    extreme = z >= z_obs - _TIE  # (cells,)
    theta = _nuisance(delta0)
    best = 0.0
    for start in range(0, len(theta), _ROWS):
        pmf = _pmf(n, delta0, theta[start : start + _ROWS])  # (rows, cells)
        best = max(best, float(pmf[:, extreme].sum(axis=1).max()))
    return min(1.0, best)


def _asymptotic_p(b: int, c: int, n: int, delta0: float) -> float:
    from scipy.stats import norm  # here: see the module docstring

    return float(norm.sf(float(tango_statistic(b, c, n, delta0))))


def p_value(b: int, c: int, n: int, delta0: float) -> float:
    """One-sided p-value of H0: difference <= delta0 (exact unconditional up to EXACT_LIMIT pairs)."""
    _check(b, c, n, delta0)
    if not -1.0 < delta0 < 1.0:
        return 0.0 if delta0 <= -1.0 else 1.0  # every difference is > -1; none exceeds 1
    return _exact_p(b, c, n, delta0) if n <= EXACT_LIMIT else _asymptotic_p(b, c, n, delta0)


def lower_bound(b: int, c: int, n: int, alpha: float = ALPHA, tol: float = 1e-5) -> float:
    """The one-sided (1 - alpha) lower confidence bound: the largest delta0 the data reject."""
    _check(b, c, n, 0.0)
    lo, hi = -1.0, (b - c) / n
    if p_value(b, c, n, lo + tol) > alpha:
        return -1.0
    # p grows with delta0: the set of rejected delta0 is (-1, bound)
    return bisect(lambda delta0: p_value(b, c, n, delta0) <= alpha, lo, hi, tol)[0]


def test(b: int, c: int, n: int, delta0: float, alpha: float = ALPHA) -> NonInferiority:
    """The non-inferiority test of ``difference > delta0`` and its confidence bound."""
    p = p_value(b, c, n, delta0)
    exact = n <= EXACT_LIMIT
    method = (
        f"exact unconditional non-inferiority test, Tango score statistic (sup over {GRID} nuisance "
        f"values), one-sided {1 - alpha:.3g}"
        if exact
        else f"Tango score test (normal approximation, {n} > {EXACT_LIMIT} pairs), one-sided {1 - alpha:.3g}"
    )
    return NonInferiority(
        n=n,
        b=b,
        c=c,
        delta0=delta0,
        difference=(b - c) / n,
        statistic=float(tango_statistic(b, c, n, delta0)),
        p_value=p,
        lower=lower_bound(b, c, n, alpha),
        alpha=alpha,
        method=method,
    )


def tango_interval(
    b: int, c: int, n: int, confidence: float = 0.95, tol: float = 1e-9
) -> tuple[float, float]:
    """Tango's two-sided asymptotic score interval of the difference (the published method)."""
    from scipy.stats import norm  # here: see the module docstring

    _check(b, c, n, 0.0)
    z = float(norm.ppf(0.5 + confidence / 2))
    d = (b - c) / n

    def root(target: float, lo: float, hi: float) -> float:
        # tango_statistic falls as delta0 rises; find where it crosses ``target``.
        lo, hi = bisect(lambda delta0: float(tango_statistic(b, c, n, delta0)) > target, lo, hi, tol)
        return (lo + hi) / 2

    low = -1.0 if float(tango_statistic(b, c, n, -1.0 + tol)) <= z else root(z, -1.0 + tol, d)
    high = 1.0 if float(tango_statistic(b, c, n, 1.0 - tol)) >= -z else root(-z, d, 1.0 - tol)
    return low, high


# ---- sizing -----------------------------------------------------------------------------------
def power(
    n: int, delta0: float, discordance: float, gain: float = 0.0, alpha: float = ALPHA, points: int = GRID
) -> float:
    """P(the test passes) for n pairs when the true difference is ``gain`` and a fraction
    ``discordance`` of the pairs is discordant (q12 + q21): enumeration, no simulation."""
    from scipy.special import xlogy  # here: see the module docstring

    q12, q21 = (discordance + gain) / 2, (discordance - gain) / 2
    if min(q12, q21) < 0 or discordance > 1:
        raise ValueError(f"a discordance of {discordance} cannot carry a difference of {gain}")
    b, c, p = p_value_table(n, delta0, points)
    _, _, logcoef = _cells(n)
    pmf = np.exp(logcoef + xlogy(b, q12) + xlogy(c, q21) + xlogy(n - b - c, 1 - q12 - q21))
    return float(pmf[p <= alpha].sum())


@dataclass(frozen=True)
class PairsPlan:
    delta0: float
    discordance: float
    gain: float
    power: float
    alpha: float
    pairs: int | None  # None: not within SIZING_CAP
    achieved_power: float | None  # at that n
    cannot_below: int  # the fewest pairs at which even no discordant pair passes


def fewest_pairs(delta0: float, alpha: float = ALPHA, cap: int = SIZING_CAP) -> int | None:
    """The fewest pairs at which the best possible data (no discordant pair) passes (None: not
    within ``cap``). The p-value of that table falls with n: doubling, then bisection."""
    hi = 8
    while p_value(0, 0, min(hi, cap), delta0) > alpha:
        if hi >= cap:
            return None
        hi *= 2
    hi = min(hi, cap)
    lo = 0  # p(lo) > alpha >= p(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if p_value(0, 0, mid, delta0) <= alpha:
            hi = mid
        else:
            lo = mid
    return hi


def _approximate_pairs(
    delta0: float, discordance: float, target_power: float, gain: float, alpha: float
) -> float:
    """The normal approximation's n (a starting point for the exact scan, and a quick "beyond the cap")."""
    from scipy.stats import norm  # here: see the module docstring

    var = discordance - gain * gain  # of one pair's difference
    return (float(norm.ppf(1 - alpha)) + float(norm.ppf(target_power))) ** 2 * var / (gain - delta0) ** 2


def pairs_for(
    delta0: float,
    discordance: float,
    target_power: float = 0.8,
    gain: float = 0.0,
    alpha: float = ALPHA,
    cap: int = SIZING_CAP,
    points: int = 101,
) -> PairsPlan:
    """The n from which the power stays >= ``target_power`` for every larger n up to ``cap``.

    ``points``: the nuisance grid of the sizing (coarser than the test's: sizing scans many n).
    The scan starts below the normal approximation's n and checks every n from the first that
    reaches the power up to twice it (or the cap): beyond that the saw-tooth's dips are smaller
    than the power's rise.
    """
    if not -1.0 < delta0 < 1.0:
        raise ValueError(f"delta0 must be in (-1, 1), got {delta0}")
    if not 0.0 < discordance <= 1.0:
        raise ValueError(f"discordance must be in (0, 1], got {discordance}")
    if not 0.0 < target_power < 1.0:
        raise ValueError(f"power must be in (0, 1), got {target_power}")
    if gain <= delta0:
        raise ValueError(f"the true gain {gain} must exceed the margin {delta0} to be demonstrable")
    first = fewest_pairs(delta0, alpha, cap)
    plan = dict(delta0=delta0, discordance=discordance, gain=gain, power=target_power, alpha=alpha)
    approx = _approximate_pairs(delta0, discordance, target_power, gain, alpha)
    if first is None or approx > 1.5 * cap:
        return PairsPlan(**plan, pairs=None, achieved_power=None, cannot_below=first or cap + 1)
    n = max(first, int(0.6 * approx))
    while n <= cap and power(n, delta0, discordance, gain, alpha, points) < target_power:
        n += 1
    if n > cap:
        return PairsPlan(**plan, pairs=None, achieved_power=None, cannot_below=first)
    top = min(cap, 2 * n)
    powers = {m: power(m, delta0, discordance, gain, alpha, points) for m in range(n, top + 1)}
    stays = top
    for m in range(top, n - 1, -1):  # down from the top: the lowest n with no dip above it
        if powers[m] < target_power:
            break
        stays = m
    if powers[stays] < target_power:
        return PairsPlan(**plan, pairs=None, achieved_power=None, cannot_below=first)
    return PairsPlan(**plan, pairs=stays, achieved_power=powers[stays], cannot_below=first)


def _check(b: int, c: int, n: int, delta0: float) -> None:
    if n < 1 or b < 0 or c < 0 or b + c > n:
        raise ValueError(f"paired counts must satisfy 0 <= b, c and b + c <= n >= 1, got b={b}, c={c}, n={n}")
    if not math.isfinite(delta0):
        raise ValueError(f"delta0 must be finite, got {delta0}")
