"""`ilgate ladder run`: train every rung under N seeds and approve complexity only for a gain.

Seed 004's rule: plain BC → chunked BC → ACT (→ latent forecast), holding release, processor,
step budget, batch size and evaluation fixed. Every (rung, seed) is trained and gated on its
own; the rung's representative is its seed with the lowest final validation loss (never
chosen on test). Then, lowest rung first:

- a rung **rejected by its own gates** is never approved, and so never a baseline;
- the first rung, lowest first, that passes its own gates with no approved rung below it is a
  **first approval**: value bounds only, no baseline (and only where the gate file allows one:
  its decision says so). Each rung's own run judges its bounds at alpha / R (R: the rungs
  offered, ``run_gates(rungs=R)``), so the ladder's false first-approval rate stays the bar's
  alpha however many rungs it offers it to (:mod:`ilgate.ladder.gain`);
- a higher rung is promoted only when the lower bound of its paired gain in success over the
  previous *approved* rung is above zero (:mod:`ilgate.ladder.gain`: a one-sided 97.5 % Welch t
  bound over both rungs' training seeds, each seed's success on the shared evaluation
  episodes) **and** a matched gate run with that rung as its baseline promotes it (every
  change bound a paired test).

A rung named ``STAGE+dagger`` (or ``STAGE+daggerR``: R rounds) is that stage's checkpoint of the
same seed after R DAgger rounds (:mod:`ilgate.dagger`: its own rollouts labelled by the scripted
expert, aggregated into a child release, retrained from scratch with the same stage and budget).
It is gated and promoted by the same rule as every other rung; what it adds over its stage is
expert queries on the policy's own states, not optimizer steps.

A rung named ``STAGE+steer`` is that stage's checkpoint of the same seed wrapped in seed 002's
deploy-time steering (:mod:`ilgate.train.steer`): a world model and a value model trained on the same
release with the same seed and budget, and ``STEER_OPTIONS`` (K = 8 candidates, noise-perturbed
copies of the base's chunk when it cannot sample, the default primitives; its checkpoint's
limitations say so). Placed above its stage, it is promoted only for a paired gain over it.

The report also shows every rung's paired difference against every lower rung, for
information; evaluates seed 004 §6's two ladder-wide checklist rows (:mod:`.checklist`) with
the mode-averaging measurement (:mod:`.modes`) and an aggregation on/off ablation of the ACT
rung (:mod:`.ablation`); and ends in one verdict line — the approved rung, or the best rung
and the bound it missed.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ilgate.dagger import check_labellable, make_options, run_dagger
from ilgate.decision import FIRST_APPROVAL, Decision
from ilgate.errors import ConfigError, IlgateError, NotFoundError, UsageError
from ilgate.fsio import atomic_write_bytes, atomic_write_json, atomic_write_text, loads_json
from ilgate.gates.base import ProgressFactory, no_progress
from ilgate.gates.config import load_gate_file
from ilgate.gates.rung import is_plain_bc, uses_vae
from ilgate.gates.runner import RunOutcome, instructed, load_inputs, run_gates
from ilgate.gates.simulation import EpisodeOutcome, SimulationSummary
from ilgate.hashing import digest, short_id
from ilgate.ladder.ablation import Ablation, aggregation_ablation
from ilgate.ladder.checklist import ChecklistRow, RungFacts, act_gain_separated, bc_failure
from ilgate.ladder.gain import (
    FIRST_APPROVAL_RULE,
    GAIN_RULE,
    Gain,
    PairedRow,
    RunEvidence,
    judge_rung,
    paired_gain,
    pairwise,
    passes_gain_rule,
)
from ilgate.ladder.modes import ModeAveraging, mode_averaging
from ilgate.ladder.presets import DEFAULT_DAGGER_EPISODES, DEFAULT_SEEDS, DEFAULT_STAGES
from ilgate.ladder.render import PRIMARY, SHOWN, markdown, plot
from ilgate.ladder.timing import TimingRow, timing_row
from ilgate.ledger import Ledger, record_promotion
from ilgate.parallel import SERIAL, Parallel, WorkerLocal, map_jobs, ray_has_gpus
from ilgate.policies import REGISTRY, STEERED
from ilgate.policies.checkpoint import CheckpointManifest, load_checkpoint, read_manifest
from ilgate.release.freeze import load_release
from ilgate.report.digest import UNHASHED
from ilgate.report.provenance import rel_path
from ilgate.signing import SigningKey
from ilgate.statistics import t_interval
from ilgate.train.loop import train
from ilgate.train.steer import steer
from ilgate.verdicts import Frozen
from ilgate.workspace import Workspace

__all__ = [
    "DEFAULT_DAGGER_EPISODES",
    "DEFAULT_SEEDS",
    "DEFAULT_STAGES",
    "FIRST_APPROVAL",
    "Gain",
    "LadderOutcome",
    "PRIMARY",
    "RungSpec",
    "SHOWN",
    "paired_gain",
    "parse_rung",
    "run_ladder",
]


@dataclass(frozen=True)
class RungSpec:
    """A rung's name: a training stage, and the DAgger rounds run on top of it (0: none), or the
    deploy-time steering wrapped around it."""

    name: str
    stage: str
    dagger_rounds: int = 0
    steered: bool = False


# The steering of a ``STAGE+steer`` rung (``ilgate steer``'s options).
STEER_OPTIONS: dict[str, Any] = {"candidates": 8, "primitives": "default", "noise_scale": 0.3}


def parse_rung(name: str) -> RungSpec:
    """``bc`` -> stage bc; ``chunked+dagger`` -> chunked after one DAgger round; ``+dagger3``: three."""
    stage, plus, rest = name.partition("+")
    if stage not in REGISTRY:
        raise UsageError(f"unknown stage {stage!r} in rung {name!r}; known: {', '.join(REGISTRY)}")
    if not plus:
        return RungSpec(name, stage)
    if rest == "steer":
        return RungSpec(name, stage, steered=True)
    match = re.fullmatch(r"dagger([0-9]*)", rest)
    rounds = int(match.group(1) or 1) if match else 0
    if rounds < 1:
        raise UsageError(
            f"rung {name!r}: after '+' expected steer, dagger or daggerR (R >= 1 rounds), e.g. "
            f"{stage}+dagger2"
        )
    return RungSpec(name, stage, rounds)


def _steered(ws: Workspace, base: CheckpointManifest, release_id: str, processor_id: str,
             train_over: dict[str, Any], seed: int, progress: bool) -> CheckpointManifest:
    """``base`` wrapped in steering, its parts trained on the release with the rung's seed and budget."""
    parts = {part: train(ws, part, release_id, processor_id, {"policy": {}, "train": dict(train_over)},
                         seed=seed, progress=progress) for part in ("world_model", "value")}
    can_sample = load_checkpoint(ws, base.checkpoint_id).policy.can_sample
    opts = {**STEER_OPTIONS, "noise_scale": None if can_sample else STEER_OPTIONS["noise_scale"]}
    return steer(ws, base.checkpoint_id, parts["world_model"].checkpoint_id, parts["value"].checkpoint_id,
                 seed=seed, **opts)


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
    episodes: tuple[EpisodeOutcome, ...]  # simulation episodes in seed order (empty: it stopped before)
    val_loss: float | None
    manifest: Any  # CheckpointManifest
    missed: str  # the first bound (or gate) that rejected it; "" when every gate passed
    dagger: str | None = None  # a DAgger rung's dagger.json (workspace-relative)

    @property
    def successes(self) -> list[bool]:
        return [e.success for e in self.episodes]

    @property
    def own_gates(self) -> bool:
        return bool(self.gate_status) and all(s == "pass" for s in self.gate_status.values())

    def evidence(self, root: Path) -> RunEvidence:
        """Its own gate run as the promotion rule reads it."""
        return RunEvidence(decision=self.decision, own_gates=self.own_gates, missed=self.missed,
                           blocking=_blocking(self.decision_path),
                           decision_path=rel_path(root, self.decision_path))


class Rung(Frozen):
    """One rung's row of ladder.json."""

    stage: str
    checkpoints: list[str]
    representative: str  # the checkpoint to promote: lowest final val loss
    seed_decisions: list[str]
    # Each seed's own gate run, in seed order: what `ilgate export` reads each seed's evidence from
    # (ladders written before it lack it).
    seed_runs: list[str] | None = None
    metrics: dict[
        str, dict[str, float | None]
    ]  # "gate.metric" -> mean, ci_low, ci_high (Student t) over seeds
    gate_status: dict[str, str]  # the representative's
    own_gates: bool  # the representative passed every gate on its own
    promoted: bool
    reason: str
    missed: str = ""  # what kept it from promotion, for the verdict ("" when promoted)
    # Present once the rung passed its own gates and a rung below it was approved (None there:
    # no paired episodes); matched_decision only after a matched run.
    gain: Gain | None = None
    matched_decision: str | None = None
    dagger_reports: list[str] | None = None  # a STAGE+dagger rung's DAgger journals, one per seed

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
    verdict: str  # one line: the approved rung, or the best rung and the bound it missed
    decision_path: str  # the approved rung's decision, else the best rung's rejection
    html_path: str  # that decision's report.html
    rungs: tuple[RungOutcome, ...]


def _final_val(manifest: CheckpointManifest) -> float | None:
    values = manifest.curves.val.values
    key = "loss" if "loss" in values else (next(iter(values)) if values else None)
    return float(values[key][-1]) if key and values[key] else None


def _trained(ws: Workspace, man: CheckpointManifest) -> CheckpointManifest:
    """The checkpoint whose validation curve stands for ``man``: a steered one's base (steering trains
    nothing, so its own curves are empty)."""
    return read_manifest(ws, man.policy_config["base"]["checkpoint_id"]) if man.stage == STEERED else man


def _sim_episodes(outcome: RunOutcome) -> tuple[EpisodeOutcome, ...]:
    sim = outcome.summary(PRIMARY[0], SimulationSummary)
    return tuple(sim.episodes) if sim else ()


def _missed(outcome: RunOutcome) -> str:
    """The first failed bound, with its value (or the first gate that failed or could not run)."""
    for r in outcome.results:
        if str(r.status) == "fail":
            bad = [t for t in r.thresholds if str(t.verdict) == "fail"]
            if bad:
                t = bad[0]
                value = f" ({t.value:.3g})" if t.value is not None else ""
                gain = f" (paired lower bound {t.gain_lower:+.3g})" if t.gain_lower is not None else ""
                return f"{r.gate}: {t.bound}{gain or value}"
            return f"{r.gate}: {r.reason}"
    for r in outcome.results:
        if str(r.status) == "skipped":
            return f"{r.gate} did not run: {r.reason}"
    return ""


def _matched_evidence(root: Path, outcome: RunOutcome) -> RunEvidence:
    """A matched gate run as the promotion rule reads it."""
    passed = bool(outcome.results) and all(str(r.status) == "pass" for r in outcome.results)
    return RunEvidence(decision=outcome.decision, own_gates=passed, missed=_missed(outcome),
                       decision_path=rel_path(root, outcome.decision_path))


def _interval(values: Sequence[float | None]) -> tuple[float | None, float | None, float | None]:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return None, None, None
    mean, lo, hi = t_interval(vals)
    return (mean, None, None) if len(vals) < 2 else (mean, lo, hi)


def _representative(runs: list[SeedRun]) -> SeedRun:
    """The rung's checkpoint to promote: lowest final val loss (never chosen on test)."""
    with_val = [r for r in runs if r.val_loss is not None]
    return min(with_val, key=lambda r: (r.val_loss, r.seed)) if with_val else min(runs, key=lambda r: r.seed)


def _blocking(decision_path: Path) -> str:
    try:
        blocking = loads_json(decision_path.read_bytes()).get("blocking") or []
    except (OSError, ValueError):
        return ""
    return "; ".join(blocking)


def train_all(ws: Workspace, release_id: str, processor_id: str, configs: dict[str, dict], seeds: int,
              parallel: Parallel, progress: ProgressFactory = no_progress
              ) -> dict[tuple[str, int], CheckpointManifest]:
    """Every (stage, seed) trained at once: as Ray tasks, or on the local worker pool (one training
    per worker, torch pinned to one thread as every training is). A training is a pure function
    of its release, config and seed, so where it ran does not change the checkpoint.

    Through Ray the workspace store must be on a filesystem every Ray node sees (README, "On a
    cluster"). A task asks for the CPUs of one training (train.num_threads) and a GPU when the
    run's device is cuda (or auto on a cluster with GPUs). Each writes its checkpoint atomically
    under its own content id, so tasks never share a file, and a retried task resumes from its
    own saved state. The manifests are read back here from the store: a worker that wrote
    somewhere this machine cannot see is an error, not a silent gap."""
    jobs = [(stage, seed) for stage in configs for seed in range(seeds)]
    over = next(iter(configs.values()))["train"]  # the same [train] for every rung (matched budgets)
    resources: dict[str, float] = {"num_cpus": float(over.get("num_threads") or 1)}
    if parallel.executor == "ray" and (
        over.get("device") == "cuda" or (over.get("device", "auto") == "auto" and ray_has_gpus(parallel))
    ):
        resources["num_gpus"] = 1.0  # resolved where the task runs: a GPU node may be another machine

    def one(job: tuple[str, int], _local: WorkerLocal) -> str:
        stage, seed = job
        return train(
            ws, stage, release_id, processor_id, configs[stage], seed=seed, progress=False
        ).checkpoint_id

    with progress(f"ladder: training {len(jobs)} checkpoints on {parallel.describe()}", len(jobs)) as advance:
        ids = map_jobs(one, jobs, parallel, advance, resources=resources)
    out = {}
    for job, checkpoint_id in zip(jobs, ids, strict=True):
        try:
            out[job] = read_manifest(ws, checkpoint_id)
        except NotFoundError as exc:
            raise IlgateError(
                f"{job[0]} seed {job[1]} was trained as {checkpoint_id} by {parallel.describe()}, "
                f"but it is not in this workspace's store ({ws.store}): the store must be on a "
                "filesystem every worker shares"
            ) from exc
    return out


def run_ladder(ws: Workspace, release_id: str, processor_id: str, *, stages: Sequence[str] = DEFAULT_STAGES,
               seeds: int = DEFAULT_SEEDS, steps: int | None = None, batch_size: int | None = None,
               episodes: int | None = None, gate_file: Path | None = None, config: dict | None = None,
               keep_going: bool = False, progress: bool = True,
               gate_progress: ProgressFactory = no_progress, signing_key: SigningKey | None = None,
               parallel: Parallel = SERIAL, dagger_episodes: int = DEFAULT_DAGGER_EPISODES,
               adopted: Sequence[str] = ()) -> LadderOutcome:
    """Train and gate every (stage, seed); approve rungs in order; write the ladder report.

    keep_going: run every gate on every checkpoint (slower; fuller comparison). By default a
    checkpoint stops at its first failed gate, like `gate run`, and cannot be promoted anyway.
    signing_key: signs every decision and the ledger entries of the promotions (as `gate run`).
    parallel: how each gate run spreads its rollouts (wall time only).
    dagger_episodes: rollouts per DAgger round of a ``STAGE+dagger`` rung.
    adopted: checkpoints trained elsewhere (`ilgate adopt`), each a rung above the trained ones in
    the order given, named by its ``--stage``. It has the one training seed it was trained with,
    so its gain interval carries no training-seed variance of its own (a paired interval over
    episodes: the gain's method and seed count say so); it is gated on the same evaluation seeds
    and promoted by the same rule.
    """
    specs = [parse_rung(s) for s in stages]
    outside = _adopted_rungs(ws, adopted, release_id, processor_id, stages)
    if len(set(stages)) != len(stages):
        raise UsageError(f"a rung is named twice in {', '.join(stages)}")
    if dagger_episodes < 1:
        raise UsageError(f"--dagger-episodes must be >= 1, got {dagger_episodes}")
    if any(spec.dagger_rounds for spec in specs):  # before any training: the expert must exist
        check_labellable(load_release(ws, release_id)[0])
    if seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {seeds}")
    conditioned = [spec.stage for spec in specs if REGISTRY[spec.stage].learns_from_labels]
    refused = [f"{spec.stage}+dagger" for spec in specs if spec.dagger_rounds and spec.stage in conditioned]
    if refused:
        raise UsageError(f"{', '.join(refused)}: DAgger rounds of a conditioned rung are not supported (its "
                         "rollouts would need the instruction each relabelled episode was driven by)")
    if conditioned and load_gate_file(gate_file or ws.gate_file).instruction is None:
        # Before any training: the gates refuse a conditioned checkpoint without an instruction.
        raise ConfigError(f"rung(s) {', '.join(conditioned)} act on an instruction: the gate file "
                          f"({gate_file or ws.gate_file}) must name one in an [instruction] table "
                          "(label = ..., reference_episode = ..., or initial_state = true)")
    train_over = dict((config or {}).get("train", {}))
    if steps is not None:
        train_over["steps"] = steps
    if batch_size is not None:
        train_over["batch_size"] = batch_size

    # Every rung may be offered a first approval on the same seeds: each own run shares the level.
    offered = len(specs) + len(outside)
    def gated(stage: str, seed: int, man: CheckpointManifest, journal: str | None) -> SeedRun:
        outcome = run_gates(load_inputs(ws, man.checkpoint_id, gate_file=gate_file), episodes=episodes,
                            keep_going=keep_going, progress=gate_progress, record=False,
                            signing_key=signing_key, parallel=parallel, reuse=True, rungs=offered)
        metrics = {f"{r.gate}.{k}": v for r in outcome.results for k, v in r.metrics.items()
                   if isinstance(v, (int, float)) and not isinstance(v, bool)}
        return SeedRun(stage, seed, man.checkpoint_id, outcome.run_id, outcome.decision,
                       outcome.decision_path, metrics, {r.gate: str(r.status) for r in outcome.results},
                       _sim_episodes(outcome), _final_val(_trained(ws, man)), man, _missed(outcome), journal)

    runs: dict[str, list[SeedRun]] = {}
    bases = list(dict.fromkeys(spec.stage for spec in specs))  # each stage trained once per seed
    configs = {stage: {"policy": dict((config or {}).get("policy", {}).get(stage, {})), "train": train_over}
               for stage in bases}
    # Through Ray, or on more than one local worker, every (stage, seed) trains at once; on one
    # worker one after another, each gated as soon as it exists.
    trained = (train_all(ws, release_id, processor_id, configs, seeds, parallel, gate_progress)
               if parallel.executor == "ray" or (parallel.workers > 1 and len(bases) * seeds > 1) else {})
    for spec in specs:
        stage = spec.name
        runs[stage] = []
        for seed in range(seeds):
            if (spec.stage, seed) not in trained:
                trained[(spec.stage, seed)] = train(
                    ws,
                    spec.stage,
                    release_id,
                    processor_id,
                    configs[spec.stage],
                    seed=seed,
                    progress=progress,
                )
            man = trained[(spec.stage, seed)]
            journal = None
            if spec.dagger_rounds:
                # DAgger on this seed's checkpoint of the stage: its last round's checkpoint is the
                # rung's (a round that fires a stop signal ends the run early; its journal says so).
                out = run_dagger(ws, man.checkpoint_id, make_options(spec.dagger_rounds, dagger_episodes,
                                                                     gate_episodes=episodes),
                                 gate_file=gate_file, progress=progress, gate_progress=gate_progress,
                                 parallel=parallel)
                man = read_manifest(ws, out.rounds[-1].checkpoint_id)
                journal = rel_path(ws.root, out.report_path)
            if spec.steered:
                man = _steered(ws, man, release_id, processor_id, train_over, seed, progress)
            runs[stage].append(gated(stage, seed, man, journal))
    for man in outside:
        runs[man.stage] = [gated(man.stage, man.seed, man, None)]
    stages = [*stages, *(m.stage for m in outside)]

    reps = {stage: _representative(runs[stage]) for stage in stages}
    outcomes = {stage: [r.successes for r in runs[stage]] for stage in stages}
    rungs: list[Rung] = []
    approved: Rung | None = None
    final_decision: Path | None = None
    ledger = Ledger(ws.ledger)
    for stage in stages:
        seed_runs, rep = runs[stage], reps[stage]
        row = _rung_row(stage, seed_runs, rep)
        over = approved.stage if approved is not None else None
        gain, matched = None, None
        if rep.own_gates and approved is not None:
            gain = paired_gain(outcomes[stage], outcomes[approved.stage])
            row["gain"] = gain
            if passes_gain_rule(gain):  # only then is the matched run worth its rollouts
                matched = run_gates(load_inputs(ws, rep.checkpoint_id, baseline=approved.representative,
                                                gate_file=gate_file),
                                    episodes=episodes, progress=gate_progress, record=True,
                                    signing_key=signing_key, parallel=parallel)
                row["matched_decision"] = rel_path(ws.root, matched.decision_path)
        verdict = judge_rung(rep.evidence(ws.root), over, gain,
                             _matched_evidence(ws.root, matched) if matched is not None else None)
        row.update(promoted=verdict.promoted, reason=verdict.reason)
        if not verdict.promoted:
            row["missed"] = verdict.missed
        if verdict.first_approval:
            row["gain"] = None  # written as null in ladder.json: nothing below it to gain over
            decision = Decision.model_validate_json(rep.decision_path.read_bytes())
            record_promotion(ledger, decision, rep.decision_path, rel_path(ws.root, rep.decision_path),
                             signing_key)
            final_decision = rep.decision_path
        elif verdict.promoted:
            final_decision = matched.decision_path
        rung = Rung(**row)  # only the keys set above are written to ladder.json
        if rung.promoted:
            approved = rung
        rungs.append(rung)

    pairs = pairwise(stages, outcomes)
    facts = [RungFacts(stage=s, manifest=reps[s].manifest, outcomes=outcomes[s],
                       bins=[e.init_bin for e in reps[s].episodes] or next(
                           ([e.init_bin for e in r.episodes] for r in runs[s] if r.episodes), []),
                       success=_interval([r.metrics.get(".".join(PRIMARY)) for r in runs[s]]),
                       own_gates=reps[s].own_gates, missed=reps[s].missed) for s in stages]
    modes, modes_why = measure_modes(ws, [reps[s] for s in stages], gate_file)
    ablation, ablation_why = measure_ablation(ws, [reps[s] for s in stages], gate_file, episodes)
    checklist = [
        bc_failure(facts, pairs, modes, modes_why),
        act_gain_separated(facts, pairs, ablation, ablation_why),
    ]
    best = _best(rungs)
    if approved is not None:
        verdict = f"promote: {approved.stage} ({approved.representative}): {approved.reason}"
    else:
        mean = best.metrics.get(".".join(PRIMARY), {}).get("mean")
        score = f"{'.'.join(PRIMARY)} {mean:.3f}" if mean is not None else "no simulation outcomes"
        verdict = (
            f"reject: no rung promoted; best rung {best.stage} ({score}) missed {best.missed or best.reason}"
        )
        final_decision = reps[best.stage].decision_path  # point at the best rung's rejection
    timing = [timing_row(s, reps[s].manifest, reps[s].decision_path.parent, reps[s].metrics) for s in stages]
    return _write(ws, release_id, processor_id, stages, seeds, train_over, episodes, rungs, approved,
                  final_decision, pairs, checklist, modes, ablation, verdict, timing,
                  dagger_episodes if any(spec.dagger_rounds for spec in specs) else None)


def _adopted_rungs(ws: Workspace, ids: Sequence[str], release_id: str, processor_id: str,
                   stages: Sequence[str]) -> list[CheckpointManifest]:
    """The adopted checkpoints' manifests, refused unless each was adopted onto this release and
    processor under a rung name of its own."""
    out: list[CheckpointManifest] = []
    for ident in ids:
        man = read_manifest(ws, ident)
        if not man.adopted:
            raise UsageError(f"--adopted {man.checkpoint_id} was trained by ilgate: name its stage in "
                             "--stages")
        if (man.release_id, man.processor_id) != (release_id, processor_id):
            raise UsageError(f"--adopted {man.checkpoint_id} is judged on {man.release_id} / "
                             f"{man.processor_id}, the ladder on {release_id} / {processor_id}")
        if man.stage in stages or man.stage in {m.stage for m in out}:
            raise UsageError(f"--adopted {man.checkpoint_id}'s stage {man.stage!r} names another rung too: "
                             "adopt it with another --stage")
        out.append(man)
    return out


def _rung_row(stage: str, seed_runs: list[SeedRun], rep: SeedRun) -> dict[str, Any]:
    """A rung's row of ladder.json before the rule's verdict: its checkpoints, seed decisions and
    per-metric intervals over seeds."""
    names = sorted({k for r in seed_runs for k in r.metrics})
    summary = {
        k: dict(
            zip(("mean", "ci_low", "ci_high"), _interval([r.metrics.get(k) for r in seed_runs]), strict=True)
        )
        for k in names
    }
    row: dict[str, Any] = {
        "stage": stage,
        "checkpoints": [r.checkpoint_id for r in seed_runs],
        "representative": rep.checkpoint_id,
        "seed_decisions": [r.decision for r in seed_runs],
        "seed_runs": [r.run_id for r in seed_runs],
        "metrics": summary,
        "gate_status": rep.gate_status,
        "own_gates": rep.own_gates,
    }
    if rep.dagger:
        row["dagger_reports"] = [r.dagger or "" for r in seed_runs]
    return row


def _best(rungs: list[Rung]) -> Rung:
    """The rung closest to promotion: highest mean success (ties: the lower rung)."""
    key = ".".join(PRIMARY)
    return max(rungs, key=lambda r: (r.metrics.get(key, {}).get("mean") is not None,
                                     r.metrics.get(key, {}).get("mean") or 0.0))


def measure_modes(ws: Workspace, reps: Sequence[SeedRun],
                  gate_file: Path | None = None) -> tuple[ModeAveraging | None, str]:
    """Mode averaging of every rung's representative (a conditioned one told what the gate file
    tells it); (None, why) when there is no plain-BC rung."""
    if not any(is_plain_bc(r.manifest) for r in reps):
        return None, "no plain-BC rung in this ladder run"
    try:
        release, release_path = load_release(ws, reps[0].manifest.release_id)
        told = load_gate_file(gate_file or ws.gate_file).instruction
        policies = {r.stage: instructed(load_checkpoint(ws, r.checkpoint_id), told, release,
                                        Path(release_path)) for r in reps}
        return mode_averaging(release, Path(release_path), list(reps[0].manifest.features.observation_keys),
                              policies), ""
    except IlgateError as exc:
        return None, str(exc)


def measure_ablation(ws: Workspace, reps: Sequence[SeedRun], gate_file: Path | None,
                     episodes: int | None) -> tuple[Ablation | None, str]:
    """Aggregation on/off of the first ACT (cVAE) rung's representative on the simulation seeds."""
    act = next((r for r in reps if uses_vae(r.manifest)), None)
    if act is None:
        return None, "no ACT rung in this ladder run"
    try:
        inputs = load_inputs(ws, act.checkpoint_id, gate_file=gate_file)
        if "simulation" not in inputs.ladder.order:
            return None, "the gate file has no simulation gate"
        return aggregation_ablation(inputs, act.stage, act.successes, episodes), ""
    except IlgateError as exc:
        return None, str(exc)


def _write(ws: Workspace, release_id: str, processor_id: str, stages: Sequence[str], seeds: int,
           train_over: dict[str, Any], episodes: int | None, rungs: list[Rung], approved: Rung | None,
           final_decision: Path, pairs: list[PairedRow], checklist: list[ChecklistRow],
           modes: ModeAveraging | None, ablation: Ablation | None, verdict: str, timing: list[TimingRow],
           dagger_episodes: int | None = None) -> LadderOutcome:
    # ilgate.ladder/3: first approval at alpha / rungs, and the Welch gain (a gain's method)
    content = {"format": "ilgate.ladder/3", "release_id": release_id, "processor_id": processor_id,
               "stages": list(stages), "seeds": seeds, "train": train_over, "episodes": episodes,
               "primary_metric": ".".join(PRIMARY), "first_approval_share": len(stages),
               "rule": {"first_approval": FIRST_APPROVAL_RULE.format(rungs=len(stages)), "gain": GAIN_RULE},
               "rungs": [r.record() for r in rungs],
               "approved_stage": approved.stage if approved else None,
               "approved_checkpoint": approved.representative if approved else None,
               "verdict": verdict,
               "pairwise": [p.model_dump(mode="json") for p in pairs],
               "checklist": [c.model_dump(mode="json") for c in checklist],
               "mode_averaging": modes.model_dump(mode="json") if modes else None,
               "aggregation_ablation": ablation.model_dump(mode="json") if ablation else None}
    if dagger_episodes is not None:  # only with a DAgger rung, so other ladders keep their ids
        content["dagger_episodes"] = dagger_episodes
    ladder_id = short_id("ladder", digest(content))
    out = ws.reports / ladder_id
    # Wall-clock facts (ladder.timing): kept beside the content, outside its digest, as a report's.
    unhashed = {"timing": [row.model_dump(mode="json") for row in timing]}
    atomic_write_json(out / "ladder.json", {**content, UNHASHED: unhashed, "ladder_id": ladder_id,
                                            "digest": digest(content)})
    atomic_write_text(out / "ladder.md", markdown(content, ladder_id, unhashed))
    atomic_write_bytes(out / "ladder.png", plot(content))
    return LadderOutcome(
        ladder_id=ladder_id, report_path=rel_path(ws.root, out / "ladder.md"),
        approved_stage=content["approved_stage"], approved_checkpoint=content["approved_checkpoint"],
        decision="promote" if approved else "reject", verdict=verdict,
        decision_path=rel_path(ws.root, Path(final_decision)),
        html_path=rel_path(ws.root, Path(final_decision).parent / "report.html"),
        rungs=tuple(RungOutcome(stage=r.stage, promoted=r.promoted, reason=r.reason,
                                representative=r.representative) for r in rungs))
