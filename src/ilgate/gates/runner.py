"""The gate runner: load the inputs once, run the ladder's gates in order, write the evidence.

It stops at the first failed gate and records the rest as skipped with the reason;
``keep_going`` runs every gate anyway (the decision is still ``reject``). The run id is a
digest of the inputs, so re-running on the same inputs overwrites ``reports/<run_id>/``
with identical hashed content. Wall-clock timings go to the report's ``unhashed`` part.

A recorded run is one attempt of its checkpoint (ilgate.attempts): its number is read from the
attempt log before the rollouts, goes into the report (outside the inputs the run id digests)
and the decision, and the attempt is appended — rejects included — before a promotion enters
the ledger.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ilgate import EVALUATOR_VERSION
from ilgate.attempts import AttemptLog, attempt_at
from ilgate.decision import AttemptRecord, RolloutSeeds, build_decision, write_decision
from ilgate.errors import ConfigError, IlgateError, UsageError
from ilgate.fsio import atomic_write_bytes, staging_dir, sweep_dead_stagings
from ilgate.gate_file import GateConfig, GateFile, InstructionSpec
from ilgate.gates import GATES
from ilgate.gates.base import (
    Gate,
    GateOptions,
    GateResult,
    GateStatus,
    GateSummary,
    ProgressFactory,
    RunContext,
    S,
    no_progress,
    summary_of,
)
from ilgate.gates.config import check_for_release, load_gate_file
from ilgate.hashing import digest, short_id
from ilgate.ledger import Ledger, LedgerEntry, previous_approved, record_promotion
from ilgate.parallel import SERIAL, Parallel
from ilgate.policies.base import Instruction, InstructionKind
from ilgate.policies.checkpoint import LoadedPolicy, load_checkpoint
from ilgate.processor import ProcessorManifest, load_processor
from ilgate.release.frames import read_frames
from ilgate.release.freeze import load_release
from ilgate.release.manifest import ReleaseManifest
from ilgate.report.build import build_report, write_report
from ilgate.report.checklist import ITEM_IDS
from ilgate.report.provenance import code_identity, file_ref, rel_path, tree_refs
from ilgate.report.section import GateSection
from ilgate.report.verify import check_decision
from ilgate.signing import SigningKey
from ilgate.workspace import Workspace

GATE_SNAPSHOT = "ladder.toml"  # the gate file as used, copied into the report folder
STAGING = ".staging"  # reports/.staging-<host>-<pid>-<run id>: a run in progress
SWAPPED = ".old"  # reports/.old-<host>-<pid>-<run id>: the report a re-run is replacing


@dataclass(frozen=True)
class RunInputs:
    """The loaded inputs of one run and the references that pin them."""

    workspace: Workspace
    candidate: LoadedPolicy
    baseline: LoadedPolicy | None
    release: ReleaseManifest
    release_path: Path
    processor: ProcessorManifest
    ladder: GateFile  # the gate file, parsed and checked against the gates
    gate_file: Path
    refs: dict[str, Any]  # report["inputs"] less run options (JSON: paths and digests)


@dataclass(frozen=True)
class RunOutcome:
    run_id: str
    decision: Literal["promote", "reject"]
    first_approval: bool  # promoted with no baseline: value bounds only
    report_dir: Path
    report_path: Path
    decision_path: Path
    results: tuple[GateResult, ...]
    # The typed summaries the gates left (gate name -> summary), e.g. the simulation gate's
    # per-episode outcomes that `ilgate ladder run` pairs across rungs.
    summaries: Mapping[str, GateSummary] = field(default_factory=dict)
    signed_by: str | None = None  # the key that signed the decision (None: unsigned)
    blocking: tuple[str, ...] = ()  # every reason the decision is not promote
    attempt: AttemptRecord | None = None  # which attempt of its checkpoint (None: an unrecorded run)

    def summary(self, gate: str, kind: type[S]) -> S | None:
        return summary_of(self.summaries, gate, kind)


# ---- loading ------------------------------------------------------------------------------
def checkpoint_refs(ws: Workspace, policy: LoadedPolicy) -> dict[str, Any]:
    m = policy.manifest
    return {
        "id": m.checkpoint_id, "stage": m.stage, "release_id": m.release_id,
        "processor_id": m.processor_id,
        "manifest": file_ref(ws.root, ws.manifest_path("checkpoints", m.checkpoint_id)),
        "folder": rel_path(ws.root, ws.checkpoint_dir(m.checkpoint_id)),
        "files": tree_refs(ws.root, ws.checkpoint_dir(m.checkpoint_id)),
    }


def instructed(policy: LoadedPolicy, spec: InstructionSpec | None, release: ReleaseManifest,
               release_path: Path) -> LoadedPolicy:
    """A conditioned checkpoint acting on the gate file's ``[instruction]``; any other as it is."""
    m = policy.manifest
    if not policy.conditioned:
        return policy
    if spec is None:
        labels = ", ".join(policy.labels()) or "none learned"
        raise ConfigError(f"checkpoint {m.checkpoint_id} is a conditioned rung ({m.stage}): the gate file "
                          f"must name its [instruction] (label = one of: {labels}; reference_episode = an "
                          f"episode of {m.release_id}; or initial_state = true)")
    if spec.label is not None:
        return policy.instructed(Instruction(InstructionKind.LABEL, label=spec.label, source=spec.describe()))
    if spec.initial_state:
        return policy.instructed(Instruction(InstructionKind.INITIAL_STATE, source=spec.describe()))
    assert spec.reference_episode is not None  # InstructionSpec holds exactly one
    if spec.reference_release is not None and spec.reference_release != release.release_id:
        raise ConfigError(f"[instruction] reference_release {spec.reference_release} is not the release "
                          f"checkpoint {m.checkpoint_id} was trained on ({release.release_id}): a reference "
                          "demonstration must come from the checkpoint's own release")
    known = {ep.episode_index: ep.split for ep in release.episodes}
    if spec.reference_episode not in known or known[spec.reference_episode] == "excluded":
        raise ConfigError(f"[instruction] reference_episode {spec.reference_episode} is not an episode of "
                          f"release {release.release_id} (it has {len(known)}, 0-{max(known, default=0)})")
    keys = list(m.features.observation_keys)
    frames = read_frames(release_path, keys, [spec.reference_episode]).episode(spec.reference_episode)
    source = (f"{spec.describe()} ({release.release_id}, {known[spec.reference_episode]} split)")
    return policy.instructed(Instruction(InstructionKind.REFERENCE, reference={k: frames[k] for k in keys},
                                         source=source))


def load_inputs(ws: Workspace, checkpoint: str, baseline: str | None = None,
                gate_file: Path | None = None) -> RunInputs:
    gate_path = Path(gate_file) if gate_file else ws.gate_file
    ladder = load_gate_file(gate_path)
    candidate = load_checkpoint(ws, checkpoint)
    base = load_checkpoint(ws, baseline) if baseline else None
    cm = candidate.manifest
    if base is not None and base.manifest.checkpoint_id == cm.checkpoint_id:
        raise UsageError(f"--baseline is the candidate itself ({cm.checkpoint_id})")
    release, release_path = load_release(ws, cm.release_id)
    processor = load_processor(ws, cm.processor_id)
    candidate = instructed(candidate, ladder.instruction, release, Path(release_path))
    if base is not None and base.manifest.release_id != cm.release_id:
        base_release, _ = load_release(ws, base.manifest.release_id)
        if base_release.task_card.task != release.task_card.task:
            raise UsageError(f"baseline {base.manifest.checkpoint_id} was trained for task "
                             f"{base_release.task_card.task!r}, the candidate for "
                             f"{release.task_card.task!r}: not a matched comparison")
    if base is not None and base.conditioned:
        base_release, base_path = load_release(ws, base.manifest.release_id)
        base = instructed(base, ladder.instruction, base_release, Path(base_path))
    return RunInputs(workspace=ws, candidate=candidate, baseline=base, release=release,
                     release_path=Path(release_path), processor=processor, ladder=ladder,
                     gate_file=gate_path, refs=input_refs(ws, candidate, base, release, processor,
                                                          gate_path, Path(release_path)))


def input_refs(ws: Workspace, candidate: LoadedPolicy, baseline: LoadedPolicy | None,
               release: ReleaseManifest, processor: ProcessorManifest, gate_path: Path,
               release_path: Path) -> dict[str, Any]:
    return {
        "checkpoint": checkpoint_refs(ws, candidate),
        "baseline": checkpoint_refs(ws, baseline) if baseline is not None else None,
        "release": {"id": release.release_id,
                    "manifest": file_ref(ws.root, ws.manifest_path("datasets", release.release_id)),
                    "files_root": rel_path(ws.root, release_path)},
        "processor": {"id": processor.processor_id,
                      "manifest": file_ref(ws.root, ws.manifest_path("processors", processor.processor_id))},
        "gate_file": {**file_ref(ws.root, gate_path), "snapshot": GATE_SNAPSHOT},
        "code": code_identity(),
        "evaluator_version": EVALUATOR_VERSION,
    }


# ---- seeds --------------------------------------------------------------------------------
def held_out_seeds(release: ReleaseManifest, start: int, n: int) -> tuple[int, ...]:
    """``n`` consecutive seeds from ``start``, skipping every seed that produced the release."""
    used = {ep.seed for ep in release.episodes if ep.seed is not None}
    seeds: list[int] = []
    s = start
    while len(seeds) < n:
        if s not in used:
            seeds.append(s)
        s += 1
    return tuple(seeds)


def _gate_seeds(options: GateOptions, release: ReleaseManifest) -> tuple[tuple[int, ...], int | None]:
    # Options models name their rollouts `episodes` and their first seed `seed`, when they have them.
    episodes = getattr(options, "episodes", None)
    seed = getattr(options, "seed", None)
    if episodes is not None:
        return held_out_seeds(release, seed or 0, episodes), episodes
    return ((seed,) if seed is not None else ()), None


def _with_episodes(cfg: GateConfig, gate: Gate, episodes: int | None) -> GateConfig:
    """The gate's config with ``--episodes`` applied, where the gate lets it set its rollouts."""
    opts = cfg.options
    if episodes is not None and gate.episodes_override and getattr(opts, "episodes", None) is not None:
        return cfg.model_copy(update={"options": opts.model_copy(update={"episodes": episodes})})
    return cfg


def rollout_seeds(inputs: RunInputs, selected: set[str], episodes: int | None,
                  registry: Mapping[str, Gate]) -> dict[str, RolloutSeeds]:
    """Each selected gate that rolls out: its first held-out seed and its episodes (the attempt's
    design, as the attempt log records it)."""
    out = {}
    for cfg in inputs.ladder.gates:
        if cfg.name in selected and cfg.name in registry:
            seeds, n = _gate_seeds(_with_episodes(cfg, registry[cfg.name], episodes).options, inputs.release)
            if n is not None:
                out[cfg.name] = RolloutSeeds(first_seed=seeds[0] if seeds else None, episodes=n)
    return out


# ---- running ------------------------------------------------------------------------------
def _select(ladder: GateFile, only: Sequence[str] | None) -> set[str]:
    if not only:
        return set(ladder.order)
    unknown = [n for n in only if n not in ladder.order]
    if unknown:
        raise UsageError(f"--only names gate(s) not in the gate file: {', '.join(unknown)}; "
                         f"the ladder runs {', '.join(ladder.order)}")
    return set(only)


def checklist_sources(registry: Mapping[str, Gate]) -> dict[str, tuple[str, ...]]:
    """Checklist item -> the gates that can give its evidence, from their declarations: main
    evidence first, then supporting evidence, each in the registry's order."""
    unknown = sorted({i for g in registry.values() for i in (*g.checklist, *g.supports)} - set(ITEM_IDS))
    if unknown:
        raise ConfigError(f"gate(s) declare unknown checklist item(s) {', '.join(unknown)}; "
                          f"known: {', '.join(ITEM_IDS)}")
    return {item: tuple(n for n, g in registry.items() if item in g.checklist)
            + tuple(n for n, g in registry.items() if item in g.supports) for item in ITEM_IDS}


def run_gates(inputs: RunInputs, *, only: Sequence[str] | None = None, episodes: int | None = None,
              keep_going: bool = False, registry: Mapping[str, Gate] | None = None,
              progress: ProgressFactory = no_progress, record: bool = True,
              signing_key: SigningKey | None = None, parallel: Parallel = SERIAL,
              reuse: bool = False, sequential: bool = False, rungs: int = 1) -> RunOutcome:
    """Run the gates in order and write the report and decision.

    record: append the attempt to the attempt log (its number is in the report and the decision;
    one past the gate file's ``[ladder] attempts`` is rejected) and a promotion to the ledger.
    ``ilgate ladder run`` scores every seed of every rung with record=False (no attempt) and
    records only the rung it approves. ``parallel``: how the rollouts
    are spread (it is not part of the run id: the report is the same bits on any worker count).
    reuse: when this run id's report and decision are already in the workspace and pass every
    check `gate check` makes, return them instead of running again (a resumed ladder run; only
    unrecorded runs: a promotion to record is always run and recorded afresh).
    sequential: every gate that can (an Options model with ``sequential``) rolls out in batches
    and stops once its success bounds are decided (ilgate.gates.stopping); recorded in the run
    options, which `gate check --policy` refuses unless the gate file's allow_overrides names it.
    rungs: the ladder rungs offered a first approval on the same seeds (`ladder run`): a run with
    no baseline judges every bound at alpha / rungs (recorded in the run options when > 1).
    """
    registry = GATES if registry is None else registry
    if episodes is not None and episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {episodes}")
    ws, ladder = inputs.workspace, inputs.ladder
    selected = _select(ladder, only)
    check_for_release(ladder, inputs.release, selected, registry)
    # Read (and so verify) the ledger now: a broken one is an IntegrityError before the rollouts.
    # Its rollback target goes to the decision and to the hardware card alike.
    previous = previous_approved(Ledger(ws.ledger), ladder.name, inputs.release.task_card.task,
                                 inputs.candidate.manifest.checkpoint_id)
    options: dict[str, Any] = {"only": sorted(selected) if only else None, "episodes": episodes,
                               "keep_going": keep_going}
    if sequential:  # only when asked: the run options (and ids) of fixed-design runs stay as they were
        options["sequential"] = True
    if rungs < 1:
        raise UsageError(f"rungs must be >= 1, got {rungs}")
    if rungs > 1:
        options["rungs"] = rungs
    refs = {**inputs.refs, "run_options": options}
    run_id = short_id("run", digest(refs))
    attempt = None
    if record:  # before the rollouts: a broken attempt log fails in a second, not an hour
        number, earlier = attempt_at(AttemptLog(ws.attempts).entries(), ladder.name,
                                     inputs.release.task_card.task, inputs.candidate.manifest.checkpoint_id,
                                     run_id)
        attempt = AttemptRecord(number=number, allowed=ladder.attempts, earlier=earlier,
                                seeds=rollout_seeds(inputs, selected, episodes, registry))

    final_dir = ws.reports / run_id
    if reuse and not record:
        reused = _reused(final_dir, run_id, registry)
        if reused is not None:
            return reused
    # A run killed outright (SIGKILL, power loss) leaves its staging folder; sweep this machine's
    # dead ones, so reports/ does not fill with them.
    sweep_dead_stagings(ws.reports, STAGING)
    sweep_dead_stagings(ws.reports, SWAPPED)
    stage_dir = staging_dir(ws.reports, STAGING, run_id)
    shutil.rmtree(stage_dir, ignore_errors=True)
    stage_dir.mkdir(parents=True)
    try:
        share = rungs if inputs.baseline is None else 1
        ran = _run_in_order(inputs, stage_dir, selected, episodes, keep_going, registry, progress, previous,
                            parallel, sequential, share)
        outcome = _write_evidence(inputs, run_id, refs, ran, registry, previous, stage_dir, final_dir,
                                  attempt, signing_key)
    except BaseException:
        shutil.rmtree(stage_dir, ignore_errors=True)
        raise
    return outcome


def _reused(final_dir: Path, run_id: str, registry: Mapping[str, Gate]) -> RunOutcome | None:
    """The finished run ``run_id`` as it stands in the workspace, if every check passes (else None:
    run it again). The run id hashes every input and the code, so the same id is the same run.
    Each gate's summary comes from the same hook as in a fresh run, on the run's kept artifacts."""
    decision_path = final_dir / "decision.json"
    if not decision_path.is_file() or not (final_dir / "report.json").is_file():
        return None
    checked = check_decision(decision_path)
    if checked.problems or checked.parsed is None or checked.report is None:
        return None
    d, report = checked.parsed, checked.report
    results = tuple(GateResult.model_validate(g) for g in report["gates"])
    summaries: dict[str, GateSummary] = {}
    for r in results:
        if r.gate in registry:
            summary = _summarize(registry[r.gate], r, final_dir / "artifacts" / r.gate)
            if summary is not None:
                summaries[r.gate] = summary
    return RunOutcome(run_id=run_id, decision=d.decision, first_approval=d.first_approval,
                      signed_by=checked.signed_by, blocking=tuple(d.blocking), report_dir=final_dir,
                      report_path=final_dir / "report.json", decision_path=decision_path, results=results,
                      summaries=summaries)


def _summarize(gate: Gate, result: GateResult, artifacts_dir: Path) -> GateSummary | None:
    """The gate's typed summary of its result (none for a gate that did not run)."""
    if result.status == GateStatus.SKIPPED:
        return None
    summary = gate.summarize(result, artifacts_dir)
    if summary is not None and (gate.Summary is None or not isinstance(summary, gate.Summary)):
        declared = gate.Summary.__name__ if gate.Summary is not None else "none"
        raise IlgateError(f"gate {gate.name!r} broke the gate interface: summarize() returned a "
                          f"{type(summary).__name__}, it declares Summary = {declared}")
    return summary


def measure_gates(
    inputs: RunInputs,
    scratch: Path,
    *,
    episodes: int | None = None,
    registry: Mapping[str, Gate] | None = None,
    progress: ProgressFactory = no_progress,
    parallel: Parallel = SERIAL,
) -> tuple[GateResult, ...]:
    """Every gate of the gate file on ``inputs`` (as --keep-going) and nothing else: no report, no
    decision, no ledger entry. The gates' artifacts go under ``scratch``, which the caller owns
    (``ilgate gate efficacy`` runs the gate file on perturbed policies this way)."""
    registry = GATES if registry is None else registry
    if episodes is not None and episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {episodes}")
    previous = previous_approved(Ledger(inputs.workspace.ledger), inputs.ladder.name,
                                 inputs.release.task_card.task, inputs.candidate.manifest.checkpoint_id)
    ran = _run_in_order(
        inputs, scratch, set(inputs.ladder.order), episodes, True, registry, progress, previous, parallel
    )
    return tuple(ran.results)


@dataclass(frozen=True)
class _Ran:
    results: list[GateResult]
    timings: dict[str, float]  # gate -> wall seconds (unhashed)
    summaries: dict[str, GateSummary]


def _run_in_order(inputs: RunInputs, stage_dir: Path, selected: set[str], episodes: int | None,
                keep_going: bool, registry: Mapping[str, Gate], progress: ProgressFactory,
                previous: LedgerEntry | None, parallel: Parallel = SERIAL, sequential: bool = False,
                share: int = 1) -> _Ran:
    ran = _Ran(results=[], timings={}, summaries={})
    first_failure: str | None = None
    for cfg in inputs.ladder.gates:
        if cfg.name not in registry:
            raise ConfigError(f"gate {cfg.name!r} is not registered; known: {', '.join(registry)}")
        gate = registry[cfg.name]
        if cfg.name not in selected:
            ran.results.append(
                GateResult(
                    gate=cfg.name,
                    owner=cfg.owner or gate.owner,
                    status=GateStatus.SKIPPED,
                    reason="not selected (--only); an unselected gate blocks promotion",
                )
            )
            continue
        if first_failure and not keep_going:
            ran.results.append(
                GateResult(
                    gate=cfg.name,
                    owner=cfg.owner or gate.owner,
                    status=GateStatus.SKIPPED,
                    reason=f"not run: gate {first_failure!r} failed first (--keep-going runs every gate)",
                )
            )
            continue
        cfg = _with_episodes(cfg, gate, episodes)
        if sequential and getattr(cfg.options, "sequential", None) is False:
            cfg = cfg.model_copy(update={"options": cfg.options.model_copy(update={"sequential": True})})
        seeds, n_episodes = _gate_seeds(cfg.options, inputs.release)
        ctx = RunContext(
            workspace=inputs.workspace, candidate=inputs.candidate, baseline=inputs.baseline,
            release=inputs.release, release_path=inputs.release_path, processor=inputs.processor,
            config=cfg, seeds=seeds, episodes=n_episodes,
            artifacts_dir=stage_dir / "artifacts" / cfg.name, report_dir=stage_dir,
            earlier={r.gate: r for r in ran.results},
            summaries={n: ran.summaries[n] for n in gate.needs if n in ran.summaries},
            previous_approved=previous, progress=progress, parallel=parallel,
            attempts=inputs.ladder.attempts * share)
        t0 = time.perf_counter()
        result = gate.run(ctx)
        ran.timings[cfg.name] = time.perf_counter() - t0
        if not isinstance(result, GateResult) or result.gate != cfg.name:
            raise IlgateError(f"gate {cfg.name!r} broke the gate interface: run() must return its own "
                              f"GateResult, got {type(result).__name__}")
        ran.results.append(result)
        summary = _summarize(gate, result, ctx.artifacts_dir)
        if summary is not None:
            ran.summaries[cfg.name] = summary
        if result.status == GateStatus.FAIL and first_failure is None:
            first_failure = cfg.name
    return ran


def _write_evidence(
    inputs: RunInputs,
    run_id: str,
    refs: dict[str, Any],
    ran: _Ran,
    registry: Mapping[str, Gate],
    previous: LedgerEntry | None,
    stage_dir: Path,
    final_dir: Path,
    attempt: AttemptRecord | None = None,
    signing_key: SigningKey | None = None,
) -> RunOutcome:
    """attempt: a recorded run's (its entry is appended, then a promotion to the ledger); None: unrecorded."""
    ws = inputs.workspace
    atomic_write_bytes(stage_dir / GATE_SNAPSHOT, inputs.gate_file.read_bytes())
    report = build_report(run_id=run_id, inputs=refs, ladder=inputs.ladder, results=ran.results,
                          candidate=inputs.candidate, baseline=inputs.baseline, release=inputs.release,
                          checklist_sources=checklist_sources(registry), timings={"gates_s": ran.timings},
                          attempt=attempt)
    # Each gate's part of the renderings, from its result as report.json holds it.
    sections: dict[str, GateSection] = {g["gate"]: registry[g["gate"]].section(g) for g in report["gates"]}
    rendered = write_report(stage_dir, report, candidate=inputs.candidate, sections=sections)
    decision = build_decision(
        report=report, report_rel=rel_path(ws.root, final_dir / "report.json"),
        rendered={name: {"path": rel_path(ws.root, final_dir / name), "sha256": sha}
                  for name, sha in rendered.items()},
        ladder=inputs.ladder.name, task=inputs.release.task_card.task,
        rollback=previous.as_rollback() if previous else None,
        allow_first_approval=inputs.ladder.allow_first_approval)
    # Signed now without a ledger position; a recorded promotion is re-signed at its position.
    write_decision(stage_dir / "decision.json", decision.signed_by(signing_key))
    _swap_into_place(stage_dir, final_dir)
    decision_rel = rel_path(ws.root, final_dir / "decision.json")
    if attempt is not None:  # every attempt, before a promotion: none is ever left out of the log
        ledger = Ledger(ws.ledger)
        AttemptLog(ws.attempts).record(decision, decision_rel, ledger.head(), signing_key)
        if decision.decision == "promote":
            decision, _ = record_promotion(ledger, decision, final_dir / "decision.json", decision_rel,
                                           signing_key)
    return RunOutcome(run_id=run_id, decision=decision.decision, first_approval=decision.first_approval,
                      signed_by=signing_key.key_id if signing_key is not None else None,
                      blocking=tuple(decision.blocking), attempt=decision.attempt,
                      report_dir=final_dir, report_path=final_dir / "report.json",
                      decision_path=final_dir / "decision.json", results=tuple(ran.results),
                      summaries=dict(ran.summaries))


def _swap_into_place(stage_dir: Path, final_dir: Path) -> None:
    """Replace ``final_dir`` by ``stage_dir`` (a re-run overwrites its own earlier report)."""
    old = staging_dir(final_dir.parent, SWAPPED, final_dir.name)
    if final_dir.exists():
        os.replace(final_dir, old)
    os.replace(stage_dir, final_dir)
    shutil.rmtree(old, ignore_errors=True)
