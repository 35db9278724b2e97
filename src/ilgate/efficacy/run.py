"""Gate efficacy, measured: the whole gate file on a checkpoint and on perturbations of it.

The clean arm is the checkpoint as loaded; every other arm wraps it with one perturbation
(:mod:`ilgate.efficacy.perturb`). Each arm runs every gate of the gate file (as --keep-going)
through :func:`ilgate.gates.runner.measure_gates`: the gates' own code, no report, no decision,
no ledger entry. An arm is *caught* by every gate that failed it, on the thresholds (or the hard
invariant) it failed, with the values. Graded families run in ascending severity and stop at the
first severity their owner catches. ``reseeds`` reruns the clean arm with every gate's seed moved
(new frames, placements, fault draws): the share of those runs the gate file rejects is its
false-reject rate on this checkpoint.

Targets (issue 9): the clean arm passes; every perturbation is caught, by its owner; every
threshold is hit by some perturbation or is a documented hard invariant. The outcome says which
hold. Nothing is written until every arm has run; a checkpoint whose gates cannot run (a gate
skipped: no simulator, no test split) is an error with nothing written.
"""

from __future__ import annotations

import itertools
import shutil
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ilgate.efficacy.perturb import Family, Perturbation, families
from ilgate.efficacy.table import render_markdown
from ilgate.errors import IlgateError
from ilgate.fsio import atomic_write_json, atomic_write_text
from ilgate.gate_file import GateFile, GateOptions, OptionUpdates
from ilgate.gates import GATES
from ilgate.gates.base import Gate, ProgressFactory, no_progress
from ilgate.gates.runner import RunInputs, measure_gates
from ilgate.gates.timing import TimingOptions, action_space, derive_contract
from ilgate.hashing import digest, short_id
from ilgate.parallel import SERIAL, Parallel
from ilgate.release.robot import is_osc
from ilgate.sim import tasks
from ilgate.statistics import wilson
from ilgate.verdicts import Direction, GateResult, GateStatus, ThresholdResult, Verdict

PAIRED = "paired 95 % bound"
RESEED_STRIDE = 10_000  # seed shift per reseeded run: far beyond any gate's episodes
REPORT_JSON, REPORT_MD = "efficacy.json", "efficacy.md"


@dataclass(frozen=True)
class Catch:
    """One reason a gate rejected an arm: a failed threshold (its bound, the value) or the gate's
    own hard check (the reason, no value)."""

    gate: str
    threshold: str
    value: float | None
    judged_on: str = "value"  # or "paired 95 % bound": a change bound's value is its paired test's bound

    def record(self) -> dict[str, Any]:
        return {
            "gate": self.gate,
            "threshold": self.threshold,
            "value": self.value,
            "judged_on": self.judged_on,
        }


@dataclass(frozen=True)
class Arm:
    """One gate-file run: the clean checkpoint, a perturbation of it, or a reseeded clean run."""

    name: str
    what: str
    statuses: dict[str, str]  # gate -> pass | fail | skipped, in gate-file order
    catches: tuple[Catch, ...]
    wall_s: float
    family: str | None = None
    owner: str | None = None
    severity: float | None = None

    @property
    def caught_by(self) -> tuple[str, ...]:
        return tuple(g for g, s in self.statuses.items() if s == GateStatus.FAIL.value)

    @property
    def passed(self) -> bool:
        return all(s == GateStatus.PASS.value for s in self.statuses.values())

    @property
    def caught_by_owner(self) -> bool:
        return self.owner in self.caught_by

    def headline(self) -> Catch | None:
        """The owner's first failed threshold when the owner caught it, else the first gate's."""
        mine = [c for c in self.catches if c.gate == self.owner]
        return (mine or list(self.catches) or [None])[0]

    def record(self) -> dict[str, Any]:
        head = self.headline()
        out = {"name": self.name, "what": self.what, "caught_by": list(self.caught_by),
               "threshold": head.threshold if head else None, "value": head.value if head else None,
               "judged_on": head.judged_on if head else None,
               "catches": [c.record() for c in self.catches], "gates": dict(self.statuses),
               "wall_s": round(self.wall_s, 3)}
        if self.family is not None:
            out |= {"family": self.family, "owner": self.owner, "severity": self.severity,
                    "caught_by_owner": self.caught_by_owner}
        return out


def _judged(t: ThresholdResult) -> tuple[str, float | None, str]:
    """A failed threshold as the table shows it: the bound, and the value it was judged on.

    A value bound is judged on the candidate's value. A change bound is judged on its paired
    test, so the candidate's own value (0.039 against `... <= 0.1`) would read as a pass: the
    table shows the one-sided 95 % bound of the change instead, in the threshold's own terms
    (candidate - baseline, or that over |baseline|), marked as such.
    """
    if t.kind != "change" or t.gain_lower is None:
        return t.bound, t.value, "value"
    relative = (t.relative_required is not None and t.relative_gain_lower is not None
                and t.relative_gain_lower < t.relative_required)
    lower = t.relative_gain_lower if relative else t.gain_lower
    sign = 1.0 if t.threshold.direction == Direction.HIGHER_IS_BETTER else -1.0
    return t.bound, sign * float(lower), PAIRED


def catches_of(results: tuple[GateResult, ...]) -> tuple[Catch, ...]:
    out = []
    for r in results:
        if r.status != GateStatus.FAIL:
            continue
        failed = [t for t in r.thresholds if t.verdict == Verdict.FAIL]
        out += [Catch(r.gate, *_judged(t)) for t in failed]
        # A failure no threshold explains: the gate's own hard check (invariant, integrity).
        if not failed or "hard invariant" in r.reason or "integrity problem" in r.reason:
            out.append(Catch(r.gate, r.reason.split(";")[0].strip(), None))
    return tuple(dict.fromkeys(out))


# ---- gate-file edits: a reseeded run's seeds, an arm's latencies (GateFile.with_options) ----------
def reseeded(ladder: GateFile, run: int) -> GateFile:
    """Every gate's first seed moved by ``run`` x RESEED_STRIDE (offline: other test frames)."""
    updates: dict[type[GateOptions], dict[str, Any]] = {}
    for g in ladder.gates:
        seed = g.options.model_dump().get("seed")
        if isinstance(seed, int):
            updates[type(g.options)] = {"seed": seed + run * RESEED_STRIDE}
    return ladder.with_options(updates)


def slow_inference_options(inputs: RunInputs) -> OptionUpdates:
    """Latencies one tick past each gate's deadline, added to every latency a gate injects.

    Only gates with a ``latency_steps`` option model inference time; the simulation gate's
    nominal profile is instant by definition (a slow policy is delay_drop's to reject).
    """
    out: dict[type[GateOptions], dict[str, Any]] = {}
    state_key = inputs.processor.state_key
    for cfg in inputs.ladder.gates:
        opts = cfg.options
        current = opts.model_dump().get("latency_steps")
        if current is None:
            continue
        timing = opts if isinstance(opts, TimingOptions) else TimingOptions()
        c = derive_contract(inputs.candidate.manifest, inputs.release, inputs.release_path, state_key, timing)
        slow = c.deadline_steps + 1
        out[type(opts)] = {"latency_steps": [x + slow for x in current] if isinstance(current, list)
                           else current + slow}
    return out


# ---- running ----------------------------------------------------------------------------------
def check_runnable(inputs: RunInputs, registry: Mapping[str, Gate]) -> None:
    """Refuse, before anything runs, what would leave a gate unable to run."""
    card = inputs.release.task_card
    cid = inputs.candidate.manifest.checkpoint_id
    unknown = [g for g in inputs.ladder.order if g not in registry]
    if unknown:
        raise IlgateError(f"gate efficacy: gate(s) {', '.join(unknown)} of the gate file are not registered; "
                          f"known: {', '.join(registry)}")
    if not card.env_name or card.task not in tasks.TASKS:
        raise IlgateError(
            f"gate efficacy: the gates cannot run on checkpoint {cid}: task {card.task!r} has no "
            f"simulator here (known: {', '.join(tasks.TASKS)}); efficacy needs every gate to run"
        )
    space = action_space(inputs.release)
    if not is_osc(space):
        # The perturbations' magnitudes (a 0.25 offset, x2.5 units, the gripper's sign) are
        # normalised OSC; on another action space they would be arbitrary, so refuse them.
        raise IlgateError(f"gate efficacy: its perturbations are defined on ilgate's OSC pose deltas; "
                          f"release {inputs.release.release_id}'s actions are {space.action_kind} in "
                          f"{', '.join(dict.fromkeys(space.units))}")


@dataclass(frozen=True)
class Outcome:
    efficacy_id: str
    checkpoint_id: str
    clean: Arm
    arms: tuple[Arm, ...]
    coverage: tuple[dict[str, Any], ...]
    graded: dict[str, dict[str, Any]]
    false_reject: dict[str, Any] | None
    wall_s: dict[str, float]
    report_dir: Path | None = None

    @property
    def targets(self) -> dict[str, Any]:
        decisive = self.deciding_arms()
        uncaught = [a.name for a in decisive if not a.caught_by]
        not_owner = [a.name for a in decisive if a.caught_by and not a.caught_by_owner]
        unhit = [c["threshold"] for c in self.coverage
                 if c["evaluated"] and not c["hit_by"] and not c["hard_invariant"]]
        return {"clean_passes": self.clean.passed, "uncaught": uncaught, "caught_but_not_by_owner": not_owner,
                "thresholds_hit_by_nothing": unhit,
                "change_bounds_not_evaluated": [c["threshold"] for c in self.coverage if not c["evaluated"]],
                "met": self.clean.passed and not uncaught and not not_owner and not unhit}

    def deciding_arms(self) -> list[Arm]:
        """Per family, the arm that decides it: the first its owner caught, else its most severe."""
        by_family: dict[str, list[Arm]] = {}
        for a in self.arms:
            by_family.setdefault(a.family or a.name, []).append(a)
        return [next((a for a in arms if a.caught_by_owner), arms[-1]) for arms in by_family.values()]

    def record(self) -> dict[str, Any]:
        return {"efficacy_id": self.efficacy_id, "checkpoint_id": self.checkpoint_id,
                "clean": self.clean.record(), "perturbations": [a.record() for a in self.arms],
                "graded": self.graded, "coverage": list(self.coverage), "false_reject": self.false_reject,
                "targets": self.targets, "wall_s": self.wall_s}


def measure(inputs: RunInputs, *, episodes: int | None = None, reseeds: int = 0, paired: bool = False,
            registry: Mapping[str, Gate] | None = None, progress: ProgressFactory = no_progress,
            on_arm: Callable[[Arm], None] | None = None,
            perturbations: tuple[Family, ...] | None = None, write: bool = True,
            parallel: Parallel = SERIAL) -> Outcome:
    """Run the clean arm, every perturbation and ``reseeds`` reseeded clean runs; write the table.

    paired: each perturbation runs with the clean checkpoint as its baseline, so the gate file's
    change bounds are tested too (paired on the same frames and seeds; shadow's driver becomes the
    clean checkpoint). Without it only value bounds judge an arm, as in a first approval.
    """
    registry = GATES if registry is None else registry
    if reseeds < 0:
        raise IlgateError(f"--reseeds must be >= 0, got {reseeds}")
    check_runnable(inputs, registry)
    fams = perturbations if perturbations is not None else families(
        inputs.release, inputs.release_path, inputs.processor, slow_inference_options(inputs),
        inputs.candidate)
    ws = inputs.workspace
    scratch = ws.scratch() / f"efficacy-{uuid.uuid4().hex}"
    t_start = time.perf_counter()
    numbers = itertools.count()

    def run_arm(name: str, what: str, candidate: Any, ladder: GateFile, p: Perturbation | None = None,
                baseline: Any = None) -> Arm:
        t0 = time.perf_counter()
        folder = scratch / f"arm-{next(numbers):03d}"
        folder.mkdir(parents=True)
        try:
            results = measure_gates(
                replace(inputs, candidate=candidate, baseline=baseline, ladder=ladder),
                folder,
                episodes=episodes,
                registry=registry,
                progress=progress,
                parallel=parallel,
            )
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        arm = Arm(name=name, what=what, statuses={r.gate: r.status.value for r in results},
                  catches=catches_of(results), wall_s=time.perf_counter() - t0,
                  family=p.family if p else None, owner=p.owner if p else None,
                  severity=p.severity if p else None)
        skipped = [r for r in results if r.status == GateStatus.SKIPPED]
        if skipped:
            raise IlgateError(f"gate efficacy: gate {skipped[0].gate} cannot run on checkpoint "
                              f"{inputs.candidate.manifest.checkpoint_id}: {skipped[0].reason}; "
                              "efficacy needs every gate of the gate file to run")
        if on_arm is not None:
            on_arm(arm)
        return arm

    try:
        clean = run_arm("clean", "the checkpoint as loaded", inputs.candidate, inputs.ladder)
        arms: list[Arm] = []
        graded: dict[str, dict[str, Any]] = {}
        for fam in fams:
            tried = []
            for p in fam.levels:
                ladder = inputs.ladder.with_options(p.gate_options) if p.gate_options else inputs.ladder
                arm = run_arm(p.name, p.what, p.wrap(inputs.candidate), ladder, p,
                              baseline=inputs.candidate if paired else None)
                tried.append(arm)
                if fam.graded and arm.caught_by_owner:
                    break
            arms += tried
            if fam.graded:
                graded[fam.name] = {
                    "owner": fam.levels[0].owner, "severities": [p.severity for p in fam.levels],
                    "tried": [a.severity for a in tried],
                    "smallest_caught": next((a.severity for a in tried if a.caught_by), None),
                    "smallest_caught_by_owner": next((a.severity for a in tried if a.caught_by_owner), None)}
        t_pert = time.perf_counter()
        reruns = [run_arm(f"reseed.{r}", f"clean, every gate's seed + {r * RESEED_STRIDE}", inputs.candidate,
                          reseeded(inputs.ladder, r)) for r in range(1, reseeds + 1)]
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    wall = {
        "clean": round(clean.wall_s, 3),
        "perturbations": round(t_pert - t_start - clean.wall_s, 3),
        "reseeds": round(time.perf_counter() - t_pert, 3),
        "total": round(time.perf_counter() - t_start, 3),
    }
    key = {"inputs": inputs.refs, "episodes": episodes, "reseeds": reseeds, "paired": paired,
           "perturbations": [p.name for f in fams for p in f.levels]}
    out = Outcome(
        efficacy_id=short_id("eff", digest(key)),
        checkpoint_id=inputs.candidate.manifest.checkpoint_id,
        clean=clean,
        arms=tuple(arms),
        coverage=coverage(inputs.ladder, arms, paired),
        graded=graded,
        false_reject=false_reject([clean, *reruns]) if reseeds else None,
        wall_s=wall,
    )
    return write_report(ws.reports, out) if write else out


def coverage(ladder: GateFile, arms: list[Arm], paired: bool = False) -> tuple[dict[str, Any], ...]:
    """Every threshold of the gate file with the perturbations that failed it (a change bound is
    evaluated only when the arms ran against the clean checkpoint: ``paired``)."""
    rows = []
    for cfg in ladder.gates:
        for t in cfg.thresholds:
            bound = t.describe()
            hit = [
                a.name for a in arms if any(c.gate == cfg.name and c.threshold == bound for c in a.catches)
            ]
            rows.append({"gate": cfg.name, "threshold": f"{cfg.name}: {bound}", "kind": t.kind, "hit_by": hit,
                         "evaluated": t.kind == "value" or paired,
                         "hard_invariant": "hard invariant" in (t.note or "").lower(),
                         "note": t.note or ""})
    return tuple(rows)


def false_reject(runs: list[Arm]) -> dict[str, Any]:
    """Share of clean runs (the first, then the reseeded) that the gate file rejected, by gate."""
    rejected = [a for a in runs if not a.passed]
    lo, hi = wilson(len(rejected), len(runs))
    by_gate: dict[str, int] = {}
    by_threshold: dict[str, int] = {}
    for a in rejected:
        for g in a.caught_by:
            by_gate[g] = by_gate.get(g, 0) + 1
        for c in a.catches:
            name = f"{c.gate}: {c.threshold}"
            by_threshold[name] = by_threshold.get(name, 0) + 1
    return {
        "runs": len(runs),
        "rejected": len(rejected),
        "rate": len(rejected) / len(runs),
        "ci95": [lo, hi],
        "by_gate": by_gate,
        "by_threshold": by_threshold,
        "runs_detail": [{"name": a.name, "passed": a.passed, "caught_by": list(a.caught_by)} for a in runs],
    }


def write_report(reports: Path, out: Outcome) -> Outcome:
    """reports/<efficacy_id>/efficacy.json and efficacy.md (atomically, each)."""
    placed = replace(out, report_dir=reports / out.efficacy_id)
    record = placed.record()
    atomic_write_json(placed.report_dir / REPORT_JSON, record)
    atomic_write_text(placed.report_dir / REPORT_MD, render_markdown(record))
    return placed
