"""`ilgate ladder run`: train every rung under N seeds and approve complexity only for a gain.

Seed 004's rule: plain BC → chunked BC → ACT (→ latent forecast), holding release, processor,
step budget, batch size and evaluation fixed; a rung is promoted only when the lower bound of
its gain over the previous *approved* rung is above zero, and it passes every gate against that
rung as its baseline. The gain interval is a paired bootstrap over evaluation episodes (the
same simulator seeds for every rung) and training seeds, so both seed variance and episode
variance widen it.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ilgate.contracts import Frozen
from ilgate.decision import Decision
from ilgate.errors import UsageError
from ilgate.fsio import atomic_write_bytes, atomic_write_json, atomic_write_text
from ilgate.gates import REGISTRY as GATE_REGISTRY
from ilgate.gates.base import ProgressFactory, no_progress
from ilgate.gates.runner import RunOutcome, load_inputs, run_gates
from ilgate.gates.simulation import SimulationSummary
from ilgate.hashing import digest, short_id
from ilgate.ledger import Ledger
from ilgate.policies import REGISTRY
from ilgate.policies.checkpoint import CheckpointManifest
from ilgate.report.provenance import rel_path
from ilgate.train.loop import train
from ilgate.workspace import Workspace

DEFAULT_STAGES = ("bc", "chunked", "act", "latent_forecast")
PRIMARY = ("simulation", "success_rate")  # the gain is measured on unassisted closed-loop success
BOOTSTRAP = 2000
Z95 = 1.959963984540054
# The ladder table's columns: the one metric each gate declares for it (Gate.ladder_metric).
SHOWN = tuple(f"{g.name}.{g.ladder_metric}" for g in GATE_REGISTRY if g.ladder_metric)


@dataclass(frozen=True)
class SeedRun:
    stage: str
    seed: int
    checkpoint_id: str
    run_id: str
    decision: str
    decision_path: Path
    metrics: dict[str, float]  # "gate.metric" -> value
    gate_status: dict[str, str]
    successes: list[bool]  # simulation episodes in seed order
    val_loss: float | None


class Gain(Frozen):
    """Success of a rung minus the approved rung's, with its paired-bootstrap 95 % interval."""

    gain: float
    ci_low: float
    ci_high: float


class Rung(Frozen):
    """One rung's row of ladder.json."""

    stage: str
    checkpoints: list[str]
    representative: str  # the checkpoint to promote: lowest final val loss
    seed_decisions: list[str]
    metrics: dict[str, dict[str, float | None]]  # "gate.metric" -> mean, ci_low, ci_high over seeds
    gate_status: dict[str, str]  # the representative's
    promoted: bool
    reason: str
    # Present in ladder.json only once the rung passed its own gates (None there: nothing approved
    # below it, or no paired episodes); matched_decision only after a matched run.
    gain: Gain | None = None
    matched_decision: str | None = None

    def record(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_unset=True)


class RungOutcome(Frozen):
    stage: str
    promoted: bool
    reason: str
    representative: str


class LadderOutcome(Frozen):
    """What `ilgate ladder run` reports (its --json object)."""

    ladder_id: str
    report_path: str  # ladder.md
    approved_stage: str | None
    approved_checkpoint: str | None
    decision: Literal["promote", "reject"]
    decision_path: str  # the approved rung's decision, else the lowest rung's rejection
    html_path: str  # that decision's report.html
    rungs: tuple[RungOutcome, ...]


def _final_val(manifest: CheckpointManifest) -> float | None:
    values = manifest.curves.val.values
    key = "loss" if "loss" in values else (next(iter(values)) if values else None)
    return float(values[key][-1]) if key and values[key] else None


def _sim_successes(outcome: RunOutcome) -> list[bool]:
    sim = outcome.summary(PRIMARY[0], SimulationSummary)
    return sim.successes if sim else []


def _interval(values: Sequence[float]) -> tuple[float | None, float | None, float | None]:
    vals = [v for v in values if v is not None]
    if not vals:
        return None, None, None
    mean = float(np.mean(vals))
    if len(vals) < 2:
        return mean, None, None
    half = Z95 * float(np.std(vals, ddof=1)) / np.sqrt(len(vals))
    return mean, mean - half, mean + half


def paired_gain(cand: list[list[bool]], base: list[list[bool]], seed: int = 0) -> Gain:
    """Gain in success of ``cand`` over ``base``: [training seed][evaluation episode] outcomes.

    Resamples training seeds of each rung independently and evaluation episodes jointly (they
    share simulator seeds), so the interval reflects both sources of variance.
    """
    c, b = np.asarray(cand, float), np.asarray(base, float)  # (S_c, E), (S_b, E)
    if c.shape[1] != b.shape[1] or c.shape[1] == 0:
        raise UsageError(f"matched rungs need the same evaluation episodes, got {c.shape[1]} and {b.shape[1]}")
    rng = np.random.default_rng(seed)
    n_eval = c.shape[1]
    gains = np.empty(BOOTSTRAP)
    for i in range(BOOTSTRAP):
        e = rng.integers(0, n_eval, n_eval)
        sc = rng.integers(0, c.shape[0], c.shape[0])
        sb = rng.integers(0, b.shape[0], b.shape[0])
        gains[i] = c[np.ix_(sc, e)].mean() - b[np.ix_(sb, e)].mean()
    return Gain(gain=float(c.mean() - b.mean()), ci_low=float(np.quantile(gains, 0.025)),
                ci_high=float(np.quantile(gains, 0.975)))


def _representative(runs: list[SeedRun]) -> SeedRun:
    """The rung's checkpoint to promote: lowest final val loss (never chosen on test)."""
    with_val = [r for r in runs if r.val_loss is not None]
    return min(with_val, key=lambda r: (r.val_loss, r.seed)) if with_val else min(runs, key=lambda r: r.seed)


def run_ladder(ws: Workspace, release_id: str, processor_id: str, *, stages: Sequence[str] = DEFAULT_STAGES,
               seeds: int = 3, steps: int | None = None, batch_size: int | None = None,
               episodes: int | None = None, gate_file: Path | None = None, config: dict | None = None,
               keep_going: bool = False, progress: bool = True,
               gate_progress: ProgressFactory = no_progress) -> LadderOutcome:
    """Train and gate every (stage, seed); approve rungs in order; write the ladder report.

    keep_going: run every gate on every checkpoint (slower; fuller comparison). By default a
    checkpoint stops at its first failed gate, like `gate run`, and cannot be promoted anyway.
    """
    unknown = [s for s in stages if s not in REGISTRY]
    if unknown:
        raise UsageError(f"unknown stage(s) {', '.join(unknown)}; known: {', '.join(REGISTRY)}")
    if seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {seeds}")
    train_over = dict((config or {}).get("train", {}))
    if steps is not None:
        train_over["steps"] = steps
    if batch_size is not None:
        train_over["batch_size"] = batch_size

    runs: dict[str, list[SeedRun]] = {}
    for stage in stages:
        runs[stage] = []
        for seed in range(seeds):
            cfg = {"policy": dict((config or {}).get("policy", {}).get(stage, {})), "train": train_over}
            man = train(ws, stage, release_id, processor_id, cfg, seed=seed, progress=progress)
            outcome = run_gates(load_inputs(ws, man.checkpoint_id, gate_file=gate_file), episodes=episodes,
                                keep_going=keep_going, progress=gate_progress, record=False)
            metrics = {f"{r.gate}.{k}": v for r in outcome.results for k, v in r.metrics.items()
                       if isinstance(v, (int, float)) and not isinstance(v, bool)}
            runs[stage].append(SeedRun(stage, seed, man.checkpoint_id, outcome.run_id, outcome.decision,
                                       outcome.decision_path, metrics,
                                       {r.gate: str(r.status) for r in outcome.results},
                                       _sim_successes(outcome), _final_val(man)))

    rungs: list[Rung] = []
    approved: Rung | None = None
    final_decision: Path | None = None
    ledger = Ledger(ws.ledger)
    for stage in stages:
        seed_runs = runs[stage]
        rep = _representative(seed_runs)
        names = sorted({k for r in seed_runs for k in r.metrics})
        summary = {k: dict(zip(("mean", "ci_low", "ci_high"), _interval([r.metrics.get(k) for r in seed_runs])))
                   for k in names}
        row: dict[str, Any] = {"stage": stage, "checkpoints": [r.checkpoint_id for r in seed_runs],
                               "representative": rep.checkpoint_id, "seed_decisions": [r.decision for r in seed_runs],
                               "metrics": summary, "gate_status": rep.gate_status}
        if rep.decision != "promote":
            row.update(promoted=False, reason=f"{stage}: its gates reject it on their own "
                                              f"(see {rel_path(ws.root, rep.decision_path)})")
        elif approved is None:
            row.update(promoted=True, gain=None,
                       reason=f"{stage}: no approved rung below it; passes every gate (rubber stamp: no baseline)")
            decision = Decision.model_validate_json(rep.decision_path.read_text())
            ledger.append_promotion(decision, rel_path(ws.root, rep.decision_path))
            final_decision = rep.decision_path
        else:
            base_runs = runs[approved.stage]
            if not rep.successes or not base_runs[0].successes:
                gain = None
            else:
                gain = paired_gain([r.successes for r in seed_runs], [r.successes for r in base_runs])
            row["gain"] = gain
            if gain is None or gain.ci_low <= 0:
                low = "n/a" if gain is None else f"{gain.ci_low:+.3f}"
                row.update(promoted=False, reason=f"no independent gain over {approved.stage} "
                                                  f"(gain lower bound {low} is not above zero)")
            else:
                matched = run_gates(load_inputs(ws, rep.checkpoint_id, baseline=approved.representative,
                                                gate_file=gate_file),
                                    episodes=episodes, progress=gate_progress, record=True)
                row["matched_decision"] = rel_path(ws.root, matched.decision_path)
                if matched.decision == "promote":
                    row.update(promoted=True, reason=f"gain over {approved.stage} "
                                                     f"{gain.gain:+.3f} [{gain.ci_low:+.3f}, {gain.ci_high:+.3f}]")
                    final_decision = matched.decision_path
                else:
                    row.update(promoted=False, reason=f"gain over {approved.stage} but the matched gate run "
                                                      f"rejects it ({row['matched_decision']})")
        rung = Rung(**row)  # only the keys set above are written to ladder.json
        if rung.promoted:
            approved = rung
        rungs.append(rung)
    if final_decision is None:  # nothing promoted: point at the lowest rung's rejection
        final_decision = _representative(runs[stages[0]]).decision_path
    return _write(ws, release_id, processor_id, stages, seeds, train_over, episodes, rungs, approved,
                  final_decision)


def _write(ws: Workspace, release_id: str, processor_id: str, stages: Sequence[str], seeds: int,
           train_over: dict[str, Any], episodes: int | None, rungs: list[Rung], approved: Rung | None,
           final_decision: Path) -> LadderOutcome:
    content = {"format": "ilgate.ladder/1", "release_id": release_id, "processor_id": processor_id,
               "stages": list(stages), "seeds": seeds, "train": train_over, "episodes": episodes,
               "primary_metric": ".".join(PRIMARY), "rungs": [r.record() for r in rungs],
               "approved_stage": approved.stage if approved else None,
               "approved_checkpoint": approved.representative if approved else None}
    ladder_id = short_id("ladder", digest(content))
    out = ws.reports / ladder_id
    atomic_write_json(out / "ladder.json", {**content, "ladder_id": ladder_id, "digest": digest(content)})
    atomic_write_text(out / "ladder.md", _markdown(content, ladder_id))
    atomic_write_bytes(out / "ladder.png", _plot(content))
    return LadderOutcome(
        ladder_id=ladder_id, report_path=rel_path(ws.root, out / "ladder.md"),
        approved_stage=content["approved_stage"], approved_checkpoint=content["approved_checkpoint"],
        decision="promote" if approved else "reject", decision_path=rel_path(ws.root, Path(final_decision)),
        html_path=rel_path(ws.root, Path(final_decision).parent / "report.html"),
        rungs=tuple(RungOutcome(stage=r.stage, promoted=r.promoted, reason=r.reason,
                                representative=r.representative) for r in rungs))


def _fmt(m: dict[str, Any] | None) -> str:
    if not m or m.get("mean") is None:
        return "—"
    if m.get("ci_low") is None:
        return f"{m['mean']:.3f}"
    return f"{m['mean']:.3f} [{m['ci_low']:.3f}, {m['ci_high']:.3f}]"


def _markdown(content: dict[str, Any], ladder_id: str) -> str:
    lines = [f"# Ladder {ladder_id}", "",
             f"Release `{content['release_id']}`, processor `{content['processor_id']}`, {content['seeds']} seed(s) "
             f"per rung, training {content['train'] or 'defaults'}, gate episodes {content['episodes'] or 'gate file'}.",
             f"Approved rung: **{content['approved_stage'] or 'none'}** "
             f"(`{content['approved_checkpoint'] or '—'}`).", "",
             "| rung | promoted | " + " | ".join(SHOWN) + " | gain over approved | reason |",
             "|---|---|" + "---|" * len(SHOWN) + "---|---|"]
    for r in content["rungs"]:
        g = r.get("gain")
        gain = "—" if not g else f"{g['gain']:+.3f} [{g['ci_low']:+.3f}, {g['ci_high']:+.3f}]"
        cells = [_fmt(r["metrics"].get(k)) for k in SHOWN]
        lines.append(f"| {r['stage']} | {'yes' if r['promoted'] else 'no'} | " + " | ".join(cells)
                     + f" | {gain} | {r['reason']} |")
    lines += ["", "Means with 95 % intervals across training seeds; the gain interval is a paired bootstrap "
              "over evaluation episodes and training seeds."]
    return "\n".join(lines) + "\n"


def _plot(content: dict[str, Any]) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.2), dpi=110)
    names = [r["stage"] for r in content["rungs"]]
    key = ".".join(PRIMARY)
    means = [r["metrics"].get(key, {}).get("mean") or 0.0 for r in content["rungs"]]
    colors = ["tab:green" if r["promoted"] else "tab:gray" for r in content["rungs"]]
    ax.bar(names, means, color=colors)
    for i, r in enumerate(content["rungs"]):
        m = r["metrics"].get(key, {})
        if m.get("ci_low") is not None:
            ax.errorbar(i, m["mean"], yerr=[[m["mean"] - m["ci_low"]], [m["ci_high"] - m["mean"]]], color="k", capsize=4)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("closed-loop success")
    ax.set_title("ladder: green = promoted")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()
