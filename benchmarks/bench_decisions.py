"""Decision accuracy of the default gate file's success bounds, from the shipped code (issue 22).

    .venv/bin/python benchmarks/bench_decisions.py [--runs 2000] [--seed 0] [--json OUT]
    .venv/bin/python benchmarks/bench_decisions.py --empirical DIR --workspace WS [--empirical-only]

Every verdict below is the shipped rule's: the simulation gate's ``summarise`` computes the
metrics and ``ilgate.verdicts.evaluate`` judges the default gate file's own thresholds on them
(value bound ``success_rate.ci_low >= 0.5``; change bound ``success_rate - baseline >= -0.15``),
at the default 60 episodes per arm, and the sequential design runs the shipped stopping rule
(``ilgate.gates.stopping``) in batches of 10 up to 60.

- **fixed design** — exact: every outcome table is judged once and weighted by its probability
  (a first approval: the binomial of the candidate's successes; a compared run: the four-cell
  multinomial of (both, candidate only, baseline only, neither) on matched seeds, with the arms'
  outcomes correlated (phi coefficient rho, through a shared per-seed difficulty).
- **sequential design** — simulated, ``--runs`` per row (its standard error in the table).
- **attempts** — a checkpoint gated again on fresh seeds: with ``[ladder] attempts = m`` every
  bound is judged at alpha / m, and the decision refuses attempt m + 1, so the chance of a false
  promotion within the allowed attempts is 1 - (1 - P_m)^m; the previous rule (alpha undivided,
  unlimited attempts) is shown beside it at 5 tries.
- **ladder** — 4 rungs of equal true success on shared seeds, first approval offered to each in
  turn: each rung's own run is judged at alpha / 4 (ilgate.ladder.gain), so the family-wise rate
  stays alpha; the previous rule (each at alpha) is simulated beside it.
- **empirical** (``--empirical DIR``): real Lift checkpoints rolled out through ``ilgate gate run
  --only simulation`` in blocks of 100 held-out seeds (``DIR/out_<checkpoint>_b<k>.json``, the
  JSON ``gate run`` printed; the per-seed outcomes are read from each report's episodes
  artifact). The first 300 seeds give the ground truth (the true success and so the right
  verdict: promote exactly when it is above 0.5); the remaining seeds are cut into independent
  sets, each judged as a gate run on them would be — fixed 60-episode sets, 20-episode sets (the
  previous default) and sequential runs consuming seeds until they stop — and the table gives
  each design's agreement with the ground-truth verdict.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from itertools import product
from pathlib import Path

import numpy as np
from scipy.special import gammaln, xlogy
from scipy.stats import binom

from ilgate import noninferiority
from ilgate.gates.config import parse_gate_text
from ilgate.gates.simulation import paired_outcomes, summarise
from ilgate.gates.stopping import StoppingRule
from ilgate.verdicts import Rules, Threshold, Verdict, evaluate
from ilgate.workspace import default_gate_text

BATCH = 10


def default_thresholds() -> tuple[Threshold, Threshold]:
    """The default gate file's simulation bounds on success: the value bound and the change bound."""
    sim = parse_gate_text(default_gate_text()).gate("simulation")
    value = next(t for t in sim.thresholds if t.metric == "success_rate.ci_low")
    change = next(t for t in sim.thresholds if t.metric == "success_rate" and t.kind == "change")
    return value, change


EPISODES = parse_gate_text(default_gate_text()).gate("simulation").options.episodes


def row(success: bool, seed: int = 0) -> dict:
    """One rollout as `summarise` reads it (only success matters to the success bounds)."""
    return {
        "seed": seed,
        "init_bin": "b",
        "epoch": None,
        "success": bool(success),
        "length": 1,
        "contact_events": 0,
        "projection_steps": 0,
        "max_contact_force": 0.0,
        "autonomous_ticks": 1,
        "underrun_ticks": 0,
        "rejections": {},
        "replans": 0,
        "policy_calls": 1,
        "violations": 0,
        "furthest_phase": "task",
        "final_phase": "task",
    }


def value_verdict(successes: list[bool], bound: Threshold, rules: Rules, sequential: bool = False) -> bool:
    metrics, _ = summarise(
        [row(s, i) for i, s in enumerate(successes)],
        ["b"],
        ["task"],
        attempts=rules.attempts,
        sequential_bound=sequential,
    )
    return (
        evaluate(bound, metrics[bound.metric], None, has_baseline=False, rules=rules).verdict == Verdict.PASS
    )


def change_verdict(
    cand: list[bool], base: list[bool], bound: Threshold, rules: Rules, sequential: bool = False
) -> bool:
    rc = [row(s, i) for i, s in enumerate(cand)]
    rb = [row(s, i) for i, s in enumerate(base)]
    paired = paired_outcomes(rc, rb, sequential=sequential)["success_rate"]
    return (
        evaluate(
            bound, sum(cand) / len(cand), sum(base) / len(base), has_baseline=True, paired=paired, rules=rules
        ).verdict
        == Verdict.PASS
    )


# ---- fixed design: exact ------------------------------------------------------------------------
def value_pass_table(n: int, bound: Threshold, rules: Rules) -> np.ndarray:
    """(n + 1,): does k successes of n pass the value bound (shipped summarise + evaluate)."""
    return np.array([value_verdict([True] * k + [False] * (n - k), bound, rules) for k in range(n + 1)])


def change_pass_table(n: int, bound: Threshold, rules: Rules) -> dict[tuple[int, int], bool]:
    """(b, c) -> does the change bound pass. The exact test's verdict depends on the counts only;
    the shipped `evaluate` is called on a sample of tables and must agree with the p-value table."""
    assert bound.absolute is not None
    b, c, p = noninferiority.p_value_table(n, bound.absolute)
    table = {(int(x), int(y)): bool(q <= rules.level) for x, y, q in zip(b, c, p, strict=True)}
    rng = np.random.default_rng(0)
    for i in rng.choice(len(b), size=min(12, len(b)), replace=False):
        x, y = int(b[i]), int(c[i])
        cand = [True] * x + [False] * y + [True] * (n - x - y)
        base = [False] * x + [True] * y + [True] * (n - x - y)
        assert change_verdict(cand, base, bound, rules) == table[(x, y)], (x, y)
    return table


def joint(p_c: float, p_b: float, rho: float) -> tuple[float, float, float, float] | None:
    """(both, candidate only, baseline only, neither) with phi coefficient rho (None: impossible)."""
    q11 = p_c * p_b + rho * math.sqrt(p_c * (1 - p_c) * p_b * (1 - p_b))
    cells = (q11, p_c - q11, p_b - q11, 1 - p_c - p_b + q11)
    return cells if min(cells) >= -1e-12 else None


def compared_promotion(
    n: int, p_c: float, p_b: float, rho: float, value_ok: np.ndarray, change_ok: dict[tuple[int, int], bool]
) -> tuple[float, float] | None:
    """Exact P(value bound passes) and P(both pass) over every 4-cell table of n matched seeds."""
    cells = joint(p_c, p_b, rho)
    if cells is None:
        return None
    q = np.clip(np.array(cells), 0.0, 1.0)
    a, b, c = (
        g.ravel() for g in np.meshgrid(np.arange(n + 1), np.arange(n + 1), np.arange(n + 1), indexing="ij")
    )
    keep = a + b + c <= n
    a, b, c = a[keep], b[keep], c[keep]
    d = n - a - b - c
    logp = (
        gammaln(n + 1)
        - gammaln(a + 1)
        - gammaln(b + 1)
        - gammaln(c + 1)
        - gammaln(d + 1)
        + xlogy(a, q[0])
        + xlogy(b, q[1])
        + xlogy(c, q[2])
        + xlogy(d, q[3])
    )
    pmf = np.exp(logp)
    v = value_ok[a + b]
    ch = np.array([change_ok[(int(x), int(y))] for x, y in zip(b, c, strict=True)])
    return float(pmf[v].sum()), float(pmf[v & ch].sum())


# ---- sequential design: simulated ---------------------------------------------------------------
def sequential_run(
    cand: np.ndarray,
    base: np.ndarray | None,
    rule: StoppingRule,
    value: Threshold,
    change: Threshold | None,
    rules: Rules,
) -> tuple[bool, int]:
    """The shipped stopping rule on one draw of outcomes; (promoted, episodes used)."""
    used = len(cand)
    for stop in range(BATCH, len(cand) + 1, BATCH):
        look = rule.look(list(cand[:stop]), list(base[:stop]) if base is not None else None)
        if look.stop:
            used = stop
            break
    c = [bool(x) for x in cand[:used]]
    ok = value_verdict(c, value, rules, sequential=True)
    if change is not None and base is not None:
        ok = ok and change_verdict(c, [bool(x) for x in base[:used]], change, rules, sequential=True)
    return ok, used


def draw_pairs(
    rng: np.random.Generator, p_c: float, p_b: float, rho: float, n: int
) -> tuple[np.ndarray, ...]:
    cells = joint(p_c, p_b, rho)
    assert cells is not None
    u = rng.random(n)
    edges = np.cumsum(cells)
    kind = np.searchsorted(edges, u, side="right").clip(0, 3)  # 0 both, 1 cand only, 2 base only, 3 neither
    return np.isin(kind, (0, 1)), np.isin(kind, (0, 2))


# ---- the report ---------------------------------------------------------------------------------
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2000, help="simulated runs per sequential row")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--empirical", type=Path, default=None, help="folder of `gate run --json` outputs")
    ap.add_argument("--empirical-only", action="store_true", help="skip the exact and simulated tables")
    ap.add_argument(
        "--workspace",
        type=Path,
        default=Path("."),
        help="the workspace the empirical reports' relative paths are in",
    )
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    value, change = default_thresholds()
    assert value.lower is not None and change.absolute is not None
    out: dict = {"value_bound": value.describe(), "change_bound": change.describe(), "episodes": EPISODES}
    print(
        f"default gate file: {value.describe()} (one-sided alpha 2.5 %), {change.describe()} "
        f"(one-sided alpha 5 %), {EPISODES} episodes per arm\n"
    )

    if not args.empirical_only:
        simulated(args, rng, value, change, out)

    if args.empirical is not None:
        out["empirical"] = empirical(args.empirical, args.workspace, value, change, Rules())
    out["seconds"] = time.perf_counter() - t0
    print(f"\n({out['seconds']:.0f} s)")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1, sort_keys=True))


def simulated(
    args: argparse.Namespace, rng: np.random.Generator, value: Threshold, change: Threshold, out: dict
) -> None:
    """The exact and simulated tables (everything but the empirical check)."""
    assert value.lower is not None and change.absolute is not None
    # 1. first approval, fixed design, exact; attempts
    print("## First approval (value bound only), fixed design — exact")
    print(
        "| true success | P(promote) n=60 | n=20 (previous default) | within 3 attempts (attempts = 3) "
        "| within 5 tries, alpha undivided (previous) |"
    )
    print("|---|---|---|---|---|")
    ok60 = value_pass_table(EPISODES, value, Rules())
    ok20 = value_pass_table(20, value, Rules())
    ok60_3 = value_pass_table(EPISODES, value, Rules(attempts=3))
    first = []
    for p in (0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7, 0.75, 0.8, 0.9, 0.95):
        pr60 = float(binom.pmf(np.arange(EPISODES + 1), EPISODES, p)[ok60].sum())
        pr20 = float(binom.pmf(np.arange(21), 20, p)[ok20].sum())
        p3 = float(binom.pmf(np.arange(EPISODES + 1), EPISODES, p)[ok60_3].sum())
        within3 = 1 - (1 - p3) ** 3
        old5 = 1 - (1 - pr60) ** 5
        first.append({"p": p, "n60": pr60, "n20": pr20, "attempts3": within3, "old_5_tries": old5})
        tag = " (false promotion)" if p <= value.lower else ""
        print(f"| {p:.2f}{tag} | {pr60:.4f} | {pr20:.4f} | {within3:.4f} | {old5:.4f} |")
    worst = max(r["n60"] for r in first if r["p"] <= value.lower)
    worst3 = max(r["attempts3"] for r in first if r["p"] <= value.lower)
    print(
        f"\nlargest false-promotion rate (true success <= {value.lower}): {worst:.4f} on one attempt, "
        f"{worst3:.4f} within 3 allowed attempts (stated alpha 0.025)\n"
    )
    out["first_approval_fixed"] = first

    # 2. compared runs, fixed design, exact
    print("## Compared with a baseline (value and change bound), fixed design — exact")
    print("| baseline | candidate | rho | P(change bound passes) | P(promote) | what it should do |")
    print("|---|---|---|---|---|---|")
    change_ok = change_pass_table(EPISODES, change, Rules())
    compared = []
    for (p_b, p_c), rho in product(
        [(0.9, 0.9), (0.9, 0.85), (0.9, 0.75), (0.9, 0.7), (0.7, 0.7), (0.7, 0.55), (0.95, 0.95), (0.8, 0.9)],
        (0.0, 0.3, 0.6),
    ):
        got = compared_promotion(EPISODES, p_c, p_b, rho, ok60, change_ok)
        if got is None:
            continue
        pv, both = got
        cells = joint(p_c, p_b, rho)
        assert cells is not None
        # the change bound alone: P over (b, c)
        p_change = change_alone(EPISODES, cells, change_ok)
        worse = p_c - p_b <= change.absolute + 1e-12
        should = "reject (worse than the margin)" if worse else "promote"
        compared.append(
            {
                "baseline": p_b,
                "candidate": p_c,
                "rho": rho,
                "change_pass": p_change,
                "promote": both,
                "worse_than_margin": worse,
            }
        )
        print(f"| {p_b:.2f} | {p_c:.2f} | {rho:.1f} | {p_change:.4f} | {both:.4f} | {should} |")
    false_change = max((r["change_pass"] for r in compared if r["worse_than_margin"]), default=0.0)
    equal = [r for r in compared if r["baseline"] == r["candidate"]]
    print(
        f"\nlargest false pass of the change bound (candidate at or beyond the -0.15 margin): "
        f"{false_change:.4f} (stated alpha 0.05)"
    )
    print(
        "false rejection of an equal candidate (1 - P(promote)): "
        + ", ".join(f"{r['candidate']:.2f}/rho {r['rho']:.1f}: {1 - r['promote']:.3f}" for r in equal)
        + "\n"
    )
    out["compared_fixed"] = compared

    # 3. sequential design, simulated
    print(
        f"## Sequential design (batches of {BATCH}, at most {EPISODES}) — {args.runs} simulated runs per row"
    )
    print("| case | P(promote) ± se | mean episodes | of the fixed design's 60 |")
    print("|---|---|---|---|")
    seq = []
    rules = Rules()
    first_rule = StoppingRule.for_gate((value,), rules, has_baseline=False)
    both_rule = StoppingRule.for_gate((value, change), rules, has_baseline=True)
    cases = [("first approval", p, None, 0.0) for p in (0.45, 0.5, 0.6, 0.75, 0.9, 0.95)]
    cases += [
        ("compared", p_c, p_b, 0.3) for p_b, p_c in ((0.9, 0.75), (0.9, 0.9), (0.95, 0.95), (0.7, 0.55))
    ]
    for kind, p_c, p_b, rho in cases:
        wins, used = 0, []
        for _ in range(args.runs):
            if p_b is None:
                cand = rng.random(EPISODES) < p_c
                ok, n = sequential_run(cand, None, first_rule, value, None, rules)
            else:
                cand, base = draw_pairs(rng, p_c, p_b, rho, EPISODES)
                ok, n = sequential_run(cand, base, both_rule, value, change, rules)
            wins += ok
            used.append(n)
        rate = wins / args.runs
        se = math.sqrt(max(rate * (1 - rate), 1e-12) / args.runs)
        label = f"{kind}: candidate {p_c:.2f}" + (
            f", baseline {p_b:.2f}, rho {rho:.1f}" if p_b is not None else ""
        )
        seq.append({"case": label, "promote": rate, "se": se, "mean_episodes": float(np.mean(used))})
        print(f"| {label} | {rate:.4f} ± {se:.4f} | {np.mean(used):.1f} | {np.mean(used) / EPISODES:.0%} |")
    out["sequential"] = seq

    # 4. the ladder's first approval
    print(f"\n## First approval in a 4-rung ladder (equal true success, shared seeds, {EPISODES} episodes)")
    print(
        "| true success | each rung at alpha / 4 (shipped), simulated "
        "| each rung at alpha (previous), simulated |"
    )
    print("|---|---|---|")
    ladder = []
    ok_split = value_pass_table(EPISODES, value, Rules(attempts=4))  # a ladder's own run: alpha / rungs
    for p in (0.45, 0.5):
        hits_split = hits_full = 0
        for _ in range(args.runs):
            ease = rng.normal(0, 1, EPISODES)  # shared per-seed difficulty
            logit = math.log(p / (1 - p)) * 1.25  # each rung's success stays ~p with the shared ease
            ks = [int((rng.random(EPISODES) < 1 / (1 + np.exp(-(logit + ease)))).sum()) for _ in range(4)]
            hits_split += any(ok_split[k] for k in ks)
            hits_full += any(ok60[k] for k in ks)
        ladder.append({"p": p, "shipped": hits_split / args.runs, "previous": hits_full / args.runs})
        print(f"| {p:.2f} | {hits_split / args.runs:.4f} | {hits_full / args.runs:.4f} |")
    out["ladder"] = ladder

    out["bootstrap_coverage"] = bootstrap_coverage(rng, max(200, args.runs // 5))


def change_alone(
    n: int, cells: tuple[float, float, float, float], change_ok: dict[tuple[int, int], bool]
) -> float:
    q12, q21 = max(cells[1], 0.0), max(cells[2], 0.0)
    rest = max(1 - q12 - q21, 0.0)
    total = 0.0
    for (b, c), ok in change_ok.items():
        if ok:
            total += math.exp(
                gammaln(n + 1)
                - gammaln(b + 1)
                - gammaln(c + 1)
                - gammaln(n - b - c + 1)
                + xlogy(b, q12)
                + xlogy(c, q21)
                + xlogy(n - b - c, rest)
            )
    return total


# ---- continuous change bounds: the bootstrap's coverage -------------------------------------------
def bootstrap_coverage(rng: np.random.Generator, reps: int) -> list[dict]:
    """How often the paired bootstrap's one-sided lower bound is below the true mean gain, at the
    sizes the default gate file uses it: 200 test frames (offline's action_l1 and endpoint error:
    skewed, correlated per frame) and 20-60 episodes (contact-force events: counts, mostly zero).
    At a nominal 95 % (the previous rule) and at the nominal 97.5 % the shipped rule computes for a
    stated alpha of 5 % (ilgate.verdicts.BOOTSTRAP_SHARE). 2,000 resamples here (the gates use
    10,000; the quantile is the same estimator); the same draws for both levels."""
    from ilgate.statistics import paired_difference
    from ilgate.verdicts import BOOTSTRAP_SHARE

    shipped = 1 - 0.05 * BOOTSTRAP_SHARE
    print(
        f"\n## Continuous change bounds: the paired bootstrap's level ({reps} simulated evaluations each; "
        f"stated alpha 0.05)"
    )
    print(
        f"| metric model | pairs | level at nominal 0.05 (previous) | level at nominal {1 - shipped:.3g} "
        "(shipped) |"
    )
    print("|---|---|---|---|")
    rows = []
    cases = {
        "frame errors: lognormal, candidate 5 % worse, correlated per frame": 200,
        "contact events per episode: zero-inflated Poisson, equal arms": 60,
        "contact events per episode: zero-inflated Poisson, equal arms (20 episodes)": 20,
    }
    for name, n in cases.items():
        misses = {0.95: 0, shipped: 0}
        for _ in range(reps):
            if name.startswith("frame"):
                shared = rng.normal(0, 0.5, n)
                base = np.exp(-2.5 + shared + rng.normal(0, 0.3, n))
                cand = base * 1.05 * np.exp(rng.normal(0, 0.1, n)) / np.exp(0.1**2 / 2)
                true_gain = -(0.05 * np.exp(-2.5 + (0.5**2 + 0.3**2) / 2))  # E[base - cand], lower is better
                pair = (cand, base)
            else:
                busy = rng.random((2, n)) < 0.15  # an episode with contact trouble at all
                counts = np.where(busy, rng.poisson(4.0, (2, n)), 0).astype(float)
                true_gain = 0.0
                pair = (counts[0], counts[1])
            seed = int(rng.integers(1 << 31))
            for level in misses:
                d = paired_difference(
                    *pair, higher_is_better=False, samples=2000, seed=seed, confidence=level
                )
                misses[level] += d.lower > true_gain + 1e-12
        prev, ship = misses[0.95] / reps, misses[shipped] / reps
        rows.append(
            {
                "case": name,
                "pairs": n,
                "level_previous": prev,
                "level_shipped": ship,
                "se": math.sqrt(max(ship * (1 - ship), 1e-12) / reps),
            }
        )
        print(f"| {name} | {n} | {prev:.3f} | {ship:.3f} ± {rows[-1]['se']:.3f} |")
    return rows


# ---- empirical --------------------------------------------------------------------------------
def _outcomes(folder: Path, workspace: Path) -> dict[str, list[tuple[int, bool]]]:
    """checkpoint -> [(seed, success)] in seed order, from the reports the JSON outputs name."""
    found: dict[str, list[tuple[int, bool]]] = {}
    for out in sorted(folder.glob("out_*_b*.json")):
        text = out.read_text().strip()
        if not text:
            continue
        ckpt = out.name[len("out_") :].rsplit("_b", 1)[0]
        report = Path(json.loads(text)["report_path"])
        if not report.is_absolute():
            report = workspace / report
        rows = json.loads((report.parent / "artifacts" / "simulation" / "episodes.json").read_text())[
            "candidate"
        ]
        found.setdefault(ckpt, []).extend((r["seed"], bool(r["success"])) for r in rows)
    return {k: sorted(v) for k, v in found.items()}


def empirical(folder: Path, workspace: Path, value: Threshold, change: Threshold, rules: Rules) -> dict:
    print("\n## Empirical: real Lift checkpoints, first approval (ground truth from the first 300 seeds)")
    print(
        "| checkpoint | ground truth (300 seeds) | right verdict | fixed 60: sets, agree "
        "| fixed 20 (previous): sets, agree | sequential (max 60): sets, agree, mean episodes |"
    )
    print("|---|---|---|---|---|---|")
    rule = StoppingRule.for_gate((value,), rules, has_baseline=False)
    table = {}
    from ilgate.statistics import wilson  # the interval the ground truth is stated with

    for ckpt, rows in _outcomes(folder, workspace).items():
        if len(rows) < 300 + 60:
            continue
        truth, rest = [s for _, s in rows[:300]], [s for _, s in rows[300:]]
        p_hat = sum(truth) / 300
        lo, hi = wilson(sum(truth), 300)
        right = p_hat > value.lower  # the bar: better than even
        fixed60 = [value_verdict(rest[i : i + 60], value, rules) for i in range(0, len(rest) - 59, 60)]
        fixed20 = [value_verdict(rest[i : i + 20], value, rules) for i in range(0, len(rest) - 19, 20)]
        seq, used, i = [], [], 0
        while i + EPISODES <= len(rest):
            ok, n = sequential_run(np.array(rest[i : i + EPISODES]), None, rule, value, None, rules)
            seq.append(ok)
            used.append(n)
            i += n

        def agree(verdicts: list[bool], right: bool = right) -> float:
            return sum(v == right for v in verdicts) / len(verdicts) if verdicts else float("nan")

        table[ckpt] = {
            "truth": p_hat,
            "truth_ci": [lo, hi],
            "right": "promote" if right else "reject",
            "fixed60": {"sets": len(fixed60), "agree": agree(fixed60)},
            "fixed20": {"sets": len(fixed20), "agree": agree(fixed20)},
            "sequential": {"sets": len(seq), "agree": agree(seq), "mean_episodes": float(np.mean(used))},
        }
        print(
            f"| {ckpt} | {p_hat:.3f} [{lo:.3f}, {hi:.3f}] | {'promote' if right else 'reject'} | "
            f"{len(fixed60)}, {agree(fixed60):.3f} | {len(fixed20)}, {agree(fixed20):.3f} | "
            f"{len(seq)}, {agree(seq):.3f}, {np.mean(used):.1f} |"
        )
    for design in ("fixed60", "fixed20", "sequential"):
        sets = sum(t[design]["sets"] for t in table.values())
        agreeing = sum(t[design]["sets"] * t[design]["agree"] for t in table.values())
        if sets:
            print(
                f"{design}: {agreeing:.0f}/{sets} seed sets agree with the ground truth "
                f"({agreeing / sets:.1%})"
            )
    return table


if __name__ == "__main__":
    main()
