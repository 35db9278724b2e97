"""The statistics a promotion rests on: intervals, paired tests and sample sizes.

One module so that every gate, the ladder and ``gate plan`` use the same rule:

- success rates get Wilson score intervals (95 %, two-sided: z = 1.96) where they are described;
  a *bound* on a success rate (``success_rate.ci_low >= 0.5``) sits on the exact Clopper-Pearson
  interval (:func:`exact_interval`, each side one-sided 2.5 %), whose lower end is a level-2.5 %
  test at every size (Wilson's is not);
- a change against a baseline on matched seeds is a *paired* comparison: the one-sided 95 %
  lower bound of the paired difference (bootstrap over matched pairs, seeded so that the
  report stays a deterministic function of its inputs), with the exact McNemar p-value beside
  it for binary outcomes;
- means across training seeds get Student-t intervals (with 3 seeds z = 1.96 is 2.2x too
  narrow);
- ``episodes_for`` sizes an evaluation: the n from which a policy of true success ``expect``
  shows an exact lower bound >= ``target`` with probability >= ``power`` at every larger n;
  ``plan_evaluation`` adds the successes that n needs and the power it reaches (`gate plan`).

Everything here is plain numpy/scipy on small arrays and returns Python floats. scipy.stats is
imported by the functions that call it, not here: `ilgate gate check` and `--help` load this
module (through ilgate.verdicts) and must not pay for importing scipy.stats (seconds of CPU on a
loaded machine) to start.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
BOOTSTRAP_SAMPLES = 10_000
BOOTSTRAP_SEED = 0  # fixed: the bound is part of the hashed report


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion; (0, 1) when n == 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At k = 0 and k = n the bound is exactly 0 / 1; rounding must not make it 1e-17 / 0.999….
    return (0.0 if successes == 0 else max(0.0, centre - half),
            1.0 if successes == n else min(1.0, centre + half))


VALUE_ALPHA = 0.025  # one-sided level of a value bound on a success rate (its 95 % two-sided interval)


def exact_interval(successes: int, n: int, alpha: float = VALUE_ALPHA) -> tuple[float, float]:
    """Clopper-Pearson bounds, each one-sided at ``alpha``: the lower bound is a level-alpha test
    of "true success <= bound" at *every* n and true success (Wilson's is not: at the bar 0.5 it
    passes 6.3 % of 4-episode runs and 3.9 % of 21-episode ones at a nominal 2.5 %). (0, 1) when
    n == 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    from scipy.stats import beta as _beta  # here, not at the top: see the module docstring
    lo = 0.0 if successes == 0 else float(_beta.ppf(alpha, successes, n - successes + 1))
    hi = 1.0 if successes == n else float(_beta.ppf(1 - alpha, successes + 1, n - successes))
    return lo, hi


def mcnemar_exact(candidate: Sequence[bool], baseline: Sequence[bool]) -> float:
    """One-sided exact McNemar p-value for "the candidate succeeds more often than the baseline".

    Only discordant pairs carry information: b = candidate succeeded where the baseline failed,
    c = the reverse. Under H0 (no difference) b ~ Binomial(b + c, 1/2); p = P(B >= b).
    """
    cand, base = _pairs(candidate, baseline)
    b = int(np.sum(cand & ~base))
    c = int(np.sum(~cand & base))
    if b + c == 0:
        return 1.0
    from scipy import stats as _sp  # here, not at the top: see the module docstring
    return float(_sp.binom.sf(b - 1, b + c, 0.5))


@dataclass(frozen=True)
class PairedDifference:
    """candidate - baseline on matched pairs, signed so that higher is better."""

    n: int
    mean: float
    lower: float  # one-sided 95 % lower bound (paired bootstrap, percentile)
    test: str  # how the bound was obtained
    p_value: float | None  # exact McNemar (binary outcomes) or None
    sd: float = 0.0  # standard deviation of the signed paired differences (ddof=1; 0 for n = 1)
    # The same on the relative scale, mean(signed difference) / |mean(baseline)|, when asked
    # for (None also when the baseline's mean is 0: a relative change from zero is unbounded).
    relative_mean: float | None = None
    relative_lower: float | None = None


def paired_difference(candidate: Sequence[float], baseline: Sequence[float], *,
                      higher_is_better: bool = True, binary: bool = False, relative: bool = False,
                      samples: int = BOOTSTRAP_SAMPLES, seed: int = BOOTSTRAP_SEED,
                      confidence: float = 0.95, ordered: bool = True, margin: float | None = None,
                      relative_margin: float | None = None) -> PairedDifference:
    """The paired difference and its one-sided ``confidence`` lower bound on matched pairs.

    relative: also bound mean(signed difference) / |mean(baseline)|, resampling numerator and
    denominator together (the baseline's mean is uncertain too).
    ordered: resample the pairs sorted (by signed difference, then baseline), so the bound is a
    function of the set of pairs and not of the order the units came in (with the resampling
    seed fixed, the same pairs in another order drew other resamples). False: evaluator v1.
    margin / relative_margin: the bound's required gain; ``p_value`` is then the bootstrap
    p-value of "the gain is below it" (the fraction of resamples below the margin).
    Binary outcomes with neither: the exact McNemar p (superiority; evaluator v1's report).
    """
    cand = np.asarray(candidate, dtype=float)
    base = np.asarray(baseline, dtype=float)
    if cand.shape != base.shape or cand.ndim != 1:
        raise ValueError(f"paired data must be two equal-length sequences, got {cand.shape} and {base.shape}")
    if cand.size == 0:
        raise ValueError("paired data is empty")
    if not 0.5 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0.5, 1), got {confidence}")
    diff = cand - base if higher_is_better else base - cand  # (n,)
    if ordered:
        order = np.lexsort((base, diff))  # the last key sorts first
        diff, base, cand = diff[order], base[order], cand[order]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, diff.size, size=(samples, diff.size))  # (S, n)
    means = diff[idx].mean(axis=1)  # (S,)
    q = 1.0 - confidence
    lower = float(np.quantile(means, q))
    rel_mean = rel_lower = None
    ratios = None
    if relative and base.mean() != 0:
        scale = np.abs(base[idx].mean(axis=1))  # (S,)
        ratios = np.divide(means, scale, out=np.full_like(means, -np.inf), where=scale > 0)  # (S,)
        rel_mean = float(diff.mean() / abs(base.mean()))
        with np.errstate(invalid="ignore"):  # -inf - -inf while interpolating: nan, handled below
            rq = float(np.quantile(ratios, q))
        # When a share q or more of the resamples have a zero baseline (a count the baseline
        # rarely shows, e.g. contact events in 1 episode of 20), the relative change is unbounded
        # below: there is no relative bound to give, and the caller falls back to "no worse than zero".
        rel_lower = rq if math.isfinite(rq) else None
    p = None
    if margin is not None:
        p = float(np.mean(means < margin - 1e-12))
    elif relative_margin is not None and ratios is not None:
        p = float(np.mean(ratios < relative_margin - 1e-12))
    elif binary and margin is None and relative_margin is None:
        c, b = (cand > 0.5, base > 0.5) if higher_is_better else (base > 0.5, cand > 0.5)
        p = mcnemar_exact(c, b)
    pct = f"{confidence * 100:.4g} %"
    return PairedDifference(n=int(diff.size), mean=float(diff.mean()), lower=lower,
                            test=f"paired bootstrap ({samples} resamples, one-sided {pct})"
                                 + (" + exact McNemar"
                                    if binary and margin is None and relative_margin is None else ""),
                            p_value=p, sd=float(diff.std(ddof=1)) if diff.size > 1 else 0.0,
                            relative_mean=rel_mean, relative_lower=rel_lower)


def bisect(holds: Callable[[float], bool], lo: float, hi: float, tol: float) -> tuple[float, float]:
    """[lo, hi] narrowed to width <= tol around where ``holds`` turns from true (at lo) to false
    (at hi): the one bisection every bound inverted from a test uses (the caller picks an end)."""
    for _ in range(400):  # 400 halvings narrow any finite interval below any tolerance
        if hi - lo <= tol:
            break
        mid = (lo + hi) / 2
        if holds(mid):
            lo = mid
        else:
            hi = mid
    return lo, hi


def normal_quantile(q: float) -> float:
    """The standard normal quantile (Wilson's z for another level)."""
    from scipy import stats as _sp  # here, not at the top: see the module docstring
    return float(_sp.norm.ppf(q))


def t_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high): Student-t interval of the mean; a single value has no width."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        raise ValueError("t_interval of no values")
    mean = float(x.mean())
    if x.size == 1:
        return mean, mean, mean
    se = float(x.std(ddof=1)) / math.sqrt(x.size)
    from scipy import stats as _sp  # here, not at the top: see the module docstring
    half = float(_sp.t.ppf(0.5 + confidence / 2, x.size - 1)) * se
    return mean, mean - half, mean + half


def bound_probability(n: int, expect: float, target: float, alpha: float = VALUE_ALPHA) -> float:
    """P(the exact lower bound >= target) for n episodes of a policy with true success ``expect``."""
    k = successes_needed(n, target, alpha)
    if k is None:
        return 0.0
    from scipy import stats as _sp  # here, not at the top: see the module docstring
    return float(_sp.binom.sf(k - 1, n, expect))


def episodes_for(target: float, expect: float, power: float = 0.8, limit: int = 20_000,
                 cap: int | None = None, alpha: float = VALUE_ALPHA) -> int:
    """The n from which P(exact lower bound >= target) stays >= power for every larger n up to
    ``cap`` (default: twice the first n that reaches it, at least 200), for true success ``expect``.

    The probability is saw-toothed in n (for target 0.9 / expect 0.97 it first reaches 80 % at
    n = 99 and falls back below it at 104-112), so the first n that reaches the power is not a
    size to recommend: a user who runs a few more episodes must not have less power.
    """
    for name, v in (("target", target), ("expect", expect), ("power", power)):
        if not 0.0 < v < 1.0:
            raise ValueError(f"{name} must be in (0, 1), got {v}")
    if expect <= target:
        raise ValueError(
            f"expect must exceed target to be demonstrable, got expect {expect} <= target {target}"
        )
    first = next((n for n in range(1, limit + 1) if bound_probability(n, expect, target, alpha) >= power),
                 None)
    if first is None:
        raise ValueError(f"no n <= {limit} reaches power {power} (target {target}, expect {expect})")
    top = min(limit, cap if cap is not None else max(2 * first, 200))
    stays = top
    for n in range(top, first - 1, -1):  # down from the cap: the lowest n with no dip above it
        if bound_probability(n, expect, target, alpha) < power:
            break
        stays = n
    return stays


def detectable_difference(n: int, sd: float = 1.0, power: float = 0.8) -> float:
    """Smallest mean paired gain a one-sided 5 % test on n pairs detects with ``power``.

    Normal approximation with the paired differences' standard deviation ``sd``; for success
    (each pair's difference is -1, 0 or 1) ``sd <= 1``, so the default is the conservative
    worst case. The report states it as "these episodes could not have detected a smaller gain".
    """
    if n <= 0:
        return float("inf")
    from scipy import stats as _sp  # here, not at the top: see the module docstring
    z_a = float(_sp.norm.ppf(0.95))
    z_b = float(_sp.norm.ppf(power))
    return (z_a + z_b) * sd / math.sqrt(n)


def _pairs(candidate: Sequence[bool], baseline: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    cand = np.asarray(candidate, dtype=bool)
    base = np.asarray(baseline, dtype=bool)
    if cand.shape != base.shape:
        raise ValueError(f"paired outcomes differ in length: {cand.size} and {base.size}")
    return cand, base


POWER = 0.8  # the chance an evaluation shows its bound that `gate plan` and the sizing warning ask for


@dataclass(frozen=True)
class EvaluationPlan:
    """The smallest evaluation that shows an exact lower bound >= target for a given policy."""

    target: float
    expect: float
    power: float
    episodes: int
    successes_needed: int  # at that n, the fewest successes whose exact lower bound reaches target
    achieved_power: float  # P(lower bound >= target) at that n for a policy of true success expect


def successes_needed(n: int, target: float, alpha: float = VALUE_ALPHA) -> int | None:
    """The fewest successes out of n whose exact lower bound is >= target (None: not even n).
    The bound rises with k: bisection."""
    if exact_interval(n, n, alpha)[0] < target:
        return None
    lo, hi = -1, n  # bound(lo) < target <= bound(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if exact_interval(mid, n, alpha)[0] >= target:
            hi = mid
        else:
            lo = mid
    return hi


def plan_evaluation(target: float, expect: float, power: float = POWER) -> EvaluationPlan:
    """Raises ValueError (naming the value) for a target, expect or power outside (0, 1)."""
    n = episodes_for(target, expect, power)
    k = successes_needed(n, target)
    assert k is not None  # episodes_for reached the power, so some k reaches the target
    return EvaluationPlan(target=target, expect=expect, power=power, episodes=n, successes_needed=k,
                achieved_power=bound_probability(n, expect, target))


def welch_interval(a: Sequence[float], b: Sequence[float],
                   confidence: float = 0.95) -> tuple[float, float, float, float]:
    """(mean(a) - mean(b), low, high, df): Welch's t interval of a difference of two means.

    Unequal variances, Welch–Satterthwaite degrees of freedom (the df and t of
    ``scipy.stats.ttest_ind(a, b, equal_var=False)``). Each sample needs two values. When both
    samples have no spread the interval has no width and df is nan (0 / 0): the data show no
    variance to put a width on, which a caller must not read as certainty.
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.size < 2 or y.size < 2:
        raise ValueError(f"welch_interval needs two values per sample, got {x.size} and {y.size}")
    diff = float(x.mean() - y.mean())
    vx, vy = float(x.var(ddof=1)) / x.size, float(y.var(ddof=1)) / y.size  # squared standard errors
    if vx + vy == 0:
        return diff, diff, diff, float("nan")
    df = (vx + vy) ** 2 / (vx ** 2 / (x.size - 1) + vy ** 2 / (y.size - 1))
    from scipy import stats as _sp  # here, not at the top: see the module docstring
    half = float(_sp.t.ppf(0.5 + confidence / 2, df)) * math.sqrt(vx + vy)
    return diff, diff - half, diff + half, float(df)
