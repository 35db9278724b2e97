"""The ladder's gain rule by simulation, at the size the ladder runs it: its false-gain rate and power.

    .venv/bin/python benchmarks/bench_gain_rule.py [--draws 4000] [--resamples 2000] [--seed 22] [--json OUT]

Two rungs, 3 training seeds x 20 evaluation episodes each, the episodes shared (tests/ladder/gain_world):
each training seed's true success is drawn around its rung's mean with between-seed spread ``sd``
(the standard deviation of true success across seeds: 0, 0.1, 0.2, 0.27), and each episode has
an ease u ~ N(0, 1) shared by both rungs, a seed succeeding on it with probability
sigmoid(a_seed + u) (a_seed set so that the seed's success over episodes is its true success).

- **false gain**: both rungs of mean true success 0.5; the rate a rule passes is its false-gain
  rate (nominal 2.5 % for both rules below);
- **power**: a true gain of +0.2 (0.4 -> 0.6) and +0.3 (0.35 -> 0.65);
- **interaction** (false gain again): equal means 0.5, but the candidate's success moves half
  as much with an episode's ease as its baseline's (slopes 0.5 and 2 on u): a rung x episode
  interaction, which no between-seed variance shows.

The rules, applied to the same draws:

- **shipped**: ``passes_gain_rule(paired_gain(cand, base))`` (ilgate.ladder.gain: a one-sided
  97.5 % Welch t bound over training seeds above zero; "fallbacks" counts the draws where every
  seed of both rungs had the same success and it paired the episodes instead);
- **previous rule** (reimplemented here, no longer in ilgate): the 2.5 % quantile of a bootstrap
  that resamples each rung's training seeds independently and the episodes jointly, above zero.
  It runs with ilgate's 2,000 resamples (``--resamples``), weighting each seed and episode by
  how often a resample picks it rather than gathering the outcomes (the same statistic, faster).

Each rate is printed with its binomial standard error. Deterministic for a given --seed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.ladder.gain_world

from tests.ladder.gain_world import draw_rungs  # noqa: E402

from ilgate.ladder.gain import paired_gain, passes_gain_rule  # noqa: E402

SEEDS, EPISODES = 3, 20
SDS = (0.0, 0.1, 0.2, 0.27)
# (label, baseline mean, candidate mean, slopes of candidate and baseline on an episode's ease)
SCENARIOS = (
    ("false gain", 0.5, 0.5, (1.0, 1.0)),
    ("power +0.2", 0.4, 0.6, (1.0, 1.0)),
    ("power +0.3", 0.35, 0.65, (1.0, 1.0)),
    ("interaction", 0.5, 0.5, (0.5, 2.0)),
)


def _counts(rng: np.random.Generator, resamples: int, n: int) -> np.ndarray:
    """How often each of n items is picked by each of ``resamples`` draws of n with replacement, (B, n)."""
    picks = rng.integers(0, n, (resamples, n)) + n * np.arange(resamples)[:, None]  # (B, n), offset per row
    return np.bincount(picks.ravel(), minlength=resamples * n).reshape(resamples, n)


def previous_rule(cand: np.ndarray, base: np.ndarray, rng: np.random.Generator, resamples: int) -> bool:
    """The bootstrap rule ilgate shipped before the Welch one, on (S_c, E) and (S_b, E) outcomes.

    Averaging the outcomes a resample's indices gather (as ilgate did) is weighting each seed and
    each episode by how often it was picked: the same statistic, computed without the gather.
    """
    w = _counts(rng, resamples, cand.shape[1])  # (B, E) episodes, shared by both rungs
    c_means, b_means = (((_counts(rng, resamples, rows.shape[0]) @ rows) * w).sum(axis=1) / rows.size
                        for rows in (cand, base))  # (B,) each: (B, S) @ (S, E) -> (B, E)
    return bool(np.quantile(c_means - b_means, 0.025) > 0)


def measure(rng: np.random.Generator, draws: int, resamples: int, sd: float, base_mean: float,
            cand_mean: float, slopes: tuple[float, float]) -> dict[str, float]:
    outcomes = draw_rungs(rng, draws, [cand_mean, base_mean], sd, SEEDS, EPISODES, slopes)  # (D, 2, S, E)
    shipped = previous = fallbacks = 0
    for o in outcomes:
        g = paired_gain(o[0], o[1])
        assert g is not None
        shipped += passes_gain_rule(g)
        fallbacks += g.method != "welch-seeds"
        previous += previous_rule(o[0].astype(float), o[1].astype(float), rng, resamples)
    return {"shipped": shipped / draws, "previous": previous / draws, "fallbacks": fallbacks / draws}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=4000, help="simulated ladders per row")
    ap.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples of the previous rule")
    ap.add_argument("--seed", type=int, default=22)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    rows = []
    for label, base_mean, cand_mean, slopes in SCENARIOS:
        for sd in SDS:
            rows.append({"scenario": label, "sd": sd, "gain": cand_mean - base_mean,
                         **measure(rng, args.draws, args.resamples, sd, base_mean, cand_mean, slopes)})

    def se(p: float) -> float:
        return math.sqrt(p * (1 - p) / args.draws)

    print(f"{SEEDS} training seeds x {EPISODES} shared episodes per rung, {args.draws} draws per row; "
          f"previous rule with {args.resamples} bootstrap resamples")
    print(f"{'scenario':<12} {'seed sd':>7} {'true gain':>9}   {'previous rule (bootstrap)':>25}   "
          f"{'shipped (Welch t)':>18}   {'fallbacks':>9}")
    for r in rows:
        print(f"{r['scenario']:<12} {r['sd']:>7.2f} {r['gain']:>+9.2f}   "
              f"{r['previous']:>16.2%} ± {se(r['previous']):.2%}   "
              f"{r['shipped']:>9.2%} ± {se(r['shipped']):.2%}   {r['fallbacks']:>9.2%}")
    print(f"({time.perf_counter() - t0:.0f} s; false gain and interaction rows are false-gain rates, "
          "nominal 2.5 %; power rows the rate a true gain passes)")
    if args.json:
        args.json.write_text(json.dumps({"draws": args.draws, "resamples": args.resamples, "seed": args.seed,
                                         "rows": rows}, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
