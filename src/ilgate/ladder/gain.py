"""A rung's gain over another: paired over evaluation episodes, resampled over training seeds.

Every rung is rolled out on the same held-out simulator seeds, so its episodes pair with any
other rung's. ``outcomes[training seed][episode]`` per rung; a training seed whose gate run
stopped before the simulation gate has no outcomes and is left out (and counted), never
padded with made-up failures or successes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from pydantic import Field

from ilgate.verdicts import Frozen
from ilgate.statistics import mcnemar_exact

BOOTSTRAP = 2000
BOOTSTRAP_SEED = 0  # the interval is part of the hashed ladder report


class Gain(Frozen):
    """Success of a rung minus another's on the same episodes, with its paired-bootstrap 95 % interval."""

    gain: float
    ci_low: float = Field(description="2.5 % quantile: the promotion rule asks it to be above zero")
    ci_high: float
    seeds: int = Field(description="the candidate rung's training seeds with outcomes")
    baseline_seeds: int = Field(description="the other rung's training seeds with outcomes")
    seeds_left_out: int = Field(description="training seeds of either rung whose run stopped before simulation")
    episodes: int = Field(description="matched evaluation episodes per seed")
    p_value: float | None = Field(None, description="exact McNemar (one-sided) when each rung has one seed")


def _with_outcomes(rows: Sequence[Sequence[bool]]) -> list[list[float]]:
    return [[float(x) for x in r] for r in rows if len(r)]


def paired_gain(cand: Sequence[Sequence[bool]], base: Sequence[Sequence[bool]], seed: int = BOOTSTRAP_SEED
                ) -> Gain | None:
    """Gain in success of ``cand`` over ``base``: [training seed][evaluation episode] outcomes.

    Resamples training seeds of each rung independently and evaluation episodes jointly (they
    share simulator seeds), so the interval reflects both sources of variance. None when either
    rung has no seed with outcomes. Seeds are matched on their common episodes (every run of
    one ladder rolls out the same seeds in the same order, so that is all of them).
    """
    c_rows, b_rows = _with_outcomes(cand), _with_outcomes(base)
    if not c_rows or not b_rows:
        return None
    n_eval = min(len(r) for r in (*c_rows, *b_rows))
    c = np.array([r[:n_eval] for r in c_rows])  # (S_c, E)
    b = np.array([r[:n_eval] for r in b_rows])  # (S_b, E)
    rng = np.random.default_rng(seed)
    e = rng.integers(0, n_eval, (BOOTSTRAP, n_eval))  # (B, E) episodes, shared by both rungs
    sc = rng.integers(0, c.shape[0], (BOOTSTRAP, c.shape[0]))  # (B, S_c)
    sb = rng.integers(0, b.shape[0], (BOOTSTRAP, b.shape[0]))  # (B, S_b)
    c_means = c[sc[:, :, None], e[:, None, :]].mean(axis=(1, 2))  # (B,)
    b_means = b[sb[:, :, None], e[:, None, :]].mean(axis=(1, 2))  # (B,)
    gains = c_means - b_means
    p = mcnemar_exact(c[0] > 0.5, b[0] > 0.5) if c.shape[0] == b.shape[0] == 1 else None
    return Gain(gain=float(c.mean() - b.mean()), ci_low=float(np.quantile(gains, 0.025)),
                ci_high=float(np.quantile(gains, 0.975)), seeds=c.shape[0], baseline_seeds=b.shape[0],
                seeds_left_out=len(cand) - c.shape[0] + len(base) - b.shape[0], episodes=n_eval, p_value=p)


class PairedRow(Frozen):
    """One cell of the ladder's table of paired differences (for information: it promotes nothing)."""

    stage: str
    over: str
    gain: Gain | None = Field(description="None: one of the two rungs has no simulation outcomes")


def pairwise(stages: Sequence[str], outcomes: Mapping[str, Sequence[Sequence[bool]]]) -> list[PairedRow]:
    """Every rung's paired gain over every lower rung, in ladder order."""
    return [PairedRow(stage=s, over=lower, gain=paired_gain(outcomes[s], outcomes[lower]))
            for i, s in enumerate(stages) for lower in stages[:i]]


def describe(g: Gain | None) -> str:
    if g is None:
        return "no paired episodes"
    p = f", McNemar p {g.p_value:.3g}" if g.p_value is not None else ""
    left = f", {g.seeds_left_out} seed(s) without outcomes left out" if g.seeds_left_out else ""
    return f"{g.gain:+.3f} [{g.ci_low:+.3f}, {g.ci_high:+.3f}]{p}{left}"
