"""Simulated ladder outcomes, for the error rates of the gain rule and of first approval (no simulator).

Rung r's training seed s has a true success m (its success rate over all initial states): the
rung's mean, spread across training seeds with standard deviation ``sd`` (a Beta of that mean and
sd; sd 0: every seed has the mean). Episode e has an ease u_e ~ N(0, 1) shared by every rung and
seed, as the ladder's rungs roll out the same simulator seeds; seed s succeeds on it with
probability sigmoid(a + slope * u_e), its offset a chosen so that its success over episodes is m
exactly. Episodes are independent draws of u, so one seed's successes are Binomial(E, m), and a
``slope`` that differs between rungs is a rung x episode interaction (one rung better on easy
initial states, the other on hard ones) at the same true success.

benchmarks/bench_gain_rule.py and tests/ladder/test_gain_rule.py share it.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache

import numpy as np

_NODES, _WEIGHTS = np.polynomial.hermite.hermgauss(80)  # E[f(u)], u ~ N(0, 1), by Gauss–Hermite
_OFFSETS = np.linspace(-30.0, 30.0, 24_001)


@cache
def _success_curve(slope: float) -> np.ndarray:
    """Success over episodes, E_u[sigmoid(a + slope u)], at each offset a of _OFFSETS (increasing)."""
    u = np.sqrt(2.0) * _NODES  # (Q,)
    p = 1.0 / (1.0 + np.exp(-(_OFFSETS[:, None] + slope * u[None, :])))  # (A, Q)
    return p @ _WEIGHTS / np.sqrt(np.pi)  # (A,)


def offsets(success: np.ndarray, slope: float = 1.0) -> np.ndarray:
    """The logit offset a at which a seed of true success ``success`` succeeds that often over episodes."""
    return np.interp(success, _success_curve(float(slope)), _OFFSETS)


def seed_success(rng: np.random.Generator, shape: tuple[int, ...], mean: float, sd: float) -> np.ndarray:
    """True success of training seeds: Beta with this mean and standard deviation (sd 0: the mean)."""
    if sd == 0:
        return np.full(shape, mean)
    if not 0 < sd ** 2 < mean * (1 - mean):
        raise ValueError(f"a success of mean {mean} cannot have sd {sd} (need 0 < sd² < mean (1 - mean))")
    nu = mean * (1 - mean) / sd ** 2 - 1
    return rng.beta(mean * nu, (1 - mean) * nu, shape)


def draw_rungs(rng: np.random.Generator, draws: int, means: Sequence[float], sd: float, seeds: int,
               episodes: int, slopes: Sequence[float] | None = None) -> np.ndarray:
    """Outcomes of ``draws`` ladder evaluations, (D, R, S, E) bool: every rung's seeds on shared episodes."""
    ease = rng.standard_normal((draws, 1, 1, episodes))  # (D, 1, 1, E): shared by every rung and seed
    out = np.empty((draws, len(means), seeds, episodes), dtype=bool)
    for r, mean in enumerate(means):
        slope = 1.0 if slopes is None else float(slopes[r])
        a = offsets(seed_success(rng, (draws, seeds), mean, sd), slope)[:, :, None]  # (D, S, 1)
        p = 1.0 / (1.0 + np.exp(-(a + slope * ease[:, 0])))  # (D, S, E)
        out[:, r] = rng.random(p.shape) < p
    return out
