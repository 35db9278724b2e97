"""The gate runner: load the inputs once, run the ladder's gates in order, write the evidence.

It stops at the first failed gate and records the rest as skipped with the reason;
``keep_going`` runs every gate anyway (the decision is still ``reject``). The run id is a
digest of the inputs, so re-running on the same inputs overwrites ``reports/<run_id>/``
with identical hashed content. Wall-clock timings go to the report's ``unhashed`` part.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ilgate import EVALUATOR_VERSION
from ilgate.errors import ConfigError, IlgateError, UsageError
from ilgate.fsio import atomic_write_bytes
from ilgate.gates.base import Gate, GateResult, GateStatus, ProgressFactory, RunContext, no_progress
from ilgate.gates.config import LadderConfig, load_gate_file
from ilgate.hashing import digest, short_id
from ilgate.ledger import Ledger
from ilgate.report.provenance import code_identity, file_ref, rel_path, tree_refs
from ilgate.workspace import Workspace

GATE_SNAPSHOT = "ladder.toml"  # the gate file as used, copied into the report folder


@dataclass(frozen=True)
class RunInputs:
    """The loaded inputs of one run and the references that pin them."""

    workspace: Workspace
    candidate: Any  # LoadedPolicy
    baseline: Any | None
    release: Any  # ReleaseManifest
    release_path: Path
    processor: Any  # ProcessorManifest
    ladder: LadderConfig
    gate_file: Path
    refs: dict[str, Any]  # report["inputs"] less run options


@dataclass(frozen=True)
class RunOutcome:
    run_id: str
    decision: str  # "promote" | "reject"
    rubber_stamp: bool
    report_dir: Path
    report_path: Path
    decision_path: Path
    results: tuple[GateResult, ...]


# ---- loading ------------------------------------------------------------------------------
# Late imports: the release, processor and training modules are heavy (torch, lerobot) and
# the gate contract must import without them.
def _load_checkpoint(ws: Workspace, ident: str):
    from ilgate.policies.checkpoint import load_checkpoint
    return load_checkpoint(ws, ident)


def _load_release(ws: Workspace, release_id: str):
    from ilgate.release.freeze import load_release
    return load_release(ws, release_id)


def _load_processor(ws: Workspace, processor_id: str):
    from ilgate.processor import load_processor
    return load_processor(ws, processor_id)


def checkpoint_refs(ws: Workspace, policy: Any) -> dict[str, Any]:
    m = policy.manifest
    return {
        "id": m.checkpoint_id, "stage": m.stage, "release_id": m.release_id,
        "processor_id": m.processor_id,
        "manifest": file_ref(ws.root, ws.manifest_path("checkpoints", m.checkpoint_id)),
        "folder": rel_path(ws.root, ws.checkpoint_dir(m.checkpoint_id)),
        "files": tree_refs(ws.root, ws.checkpoint_dir(m.checkpoint_id)),
    }


def load_inputs(ws: Workspace, checkpoint: str, baseline: str | None = None,
                gate_file: Path | None = None) -> RunInputs:
    gate_path = Path(gate_file) if gate_file else ws.gate_file
    ladder = load_gate_file(gate_path)
    candidate = _load_checkpoint(ws, checkpoint)
    base = _load_checkpoint(ws, baseline) if baseline else None
    cm = candidate.manifest
    if base is not None and base.manifest.checkpoint_id == cm.checkpoint_id:
        raise UsageError(f"--baseline is the candidate itself ({cm.checkpoint_id})")
    release, release_path = _load_release(ws, cm.release_id)
    processor = _load_processor(ws, cm.processor_id)
    if base is not None and base.manifest.release_id != cm.release_id:
        base_release, _ = _load_release(ws, base.manifest.release_id)
        if base_release.task_card.task != release.task_card.task:
            raise UsageError(f"baseline {base.manifest.checkpoint_id} was trained for task "
                             f"{base_release.task_card.task!r}, the candidate for "
                             f"{release.task_card.task!r}: not a matched comparison")
    return RunInputs(workspace=ws, candidate=candidate, baseline=base, release=release,
                     release_path=Path(release_path), processor=processor, ladder=ladder,
                     gate_file=gate_path, refs=input_refs(ws, candidate, base, release, processor,
                                                          gate_path, Path(release_path)))


def input_refs(ws: Workspace, candidate: Any, baseline: Any | None, release: Any, processor: Any,
               gate_path: Path, release_path: Path) -> dict[str, Any]:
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
def held_out_seeds(release: Any, start: int, n: int) -> tuple[int, ...]:
    """``n`` consecutive seeds from ``start``, skipping every seed that produced the release."""
    used = {ep.seed for ep in release.episodes if ep.seed is not None}
    seeds, s = [], start
    while len(seeds) < n:
        if s not in used:
            seeds.append(s)
        s += 1
    return tuple(seeds)


def _gate_seeds(options: Any, release: Any) -> tuple[tuple[int, ...], int | None]:
    episodes = getattr(options, "episodes", None)
    seed = getattr(options, "seed", None)
    if episodes is not None:
        return held_out_seeds(release, seed or 0, episodes), episodes
    return ((seed,) if seed is not None else ()), None


# ---- running ------------------------------------------------------------------------------
def _select(ladder: LadderConfig, only: Sequence[str] | None) -> set[str]:
    if not only:
        return set(ladder.order)
    unknown = [n for n in only if n not in ladder.order]
    if unknown:
        raise UsageError(f"--only names gate(s) not in the gate file: {', '.join(unknown)}; "
                         f"the ladder runs {', '.join(ladder.order)}")
    return set(only)


def run_gates(inputs: RunInputs, *, only: Sequence[str] | None = None, episodes: int | None = None,
              keep_going: bool = False, registry: Mapping[str, Gate] | None = None,
              progress: ProgressFactory = no_progress, record: bool = True) -> RunOutcome:
    """Run the gates in order and write the report and decision.

    record: append a promotion to the ledger. ``ilgate ladder run`` scores every seed of every
    rung with record=False and records only the rung it approves.
    """
    if registry is None:
        from ilgate.gates import GATES as registry  # noqa: N811
    if episodes is not None and episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {episodes}")
    ws, ladder = inputs.workspace, inputs.ladder
    selected = _select(ladder, only)
    Ledger(ws.ledger).entries()  # a broken ledger is an IntegrityError now, not after the rollouts
    options = {"only": sorted(selected) if only else None, "episodes": episodes, "keep_going": keep_going}
    refs = {**inputs.refs, "run_options": options}
    run_id = short_id("run", digest(refs))

    final_dir = ws.reports / run_id
    stage_dir = ws.reports / f".staging-{run_id}-{os.getpid()}"
    shutil.rmtree(stage_dir, ignore_errors=True)
    stage_dir.mkdir(parents=True)
    try:
        results, timings = _run_ladder(inputs, stage_dir, selected, episodes, keep_going, registry,
                                       progress)
        outcome = _write_evidence(inputs, run_id, refs, results, timings, stage_dir, final_dir, record)
    except BaseException:
        shutil.rmtree(stage_dir, ignore_errors=True)
        raise
    return outcome


def _run_ladder(inputs: RunInputs, stage_dir: Path, selected: set[str], episodes: int | None,
                keep_going: bool, registry: Mapping[str, Gate],
                progress: ProgressFactory) -> tuple[list[GateResult], dict[str, float]]:
    results: list[GateResult] = []
    timings: dict[str, float] = {}
    first_failure: str | None = None
    for cfg in inputs.ladder.gates:
        if cfg.name not in registry:
            raise ConfigError(f"gate {cfg.name!r} is not registered; known: {', '.join(registry)}")
        gate = registry[cfg.name]
        if cfg.name not in selected:
            results.append(GateResult(gate=cfg.name, owner=cfg.owner, status=GateStatus.SKIPPED,
                                      reason="not selected (--only); an unselected gate blocks promotion"))
            continue
        if first_failure and not keep_going:
            results.append(GateResult(gate=cfg.name, owner=cfg.owner, status=GateStatus.SKIPPED,
                                      reason=f"not run: gate {first_failure!r} failed first "
                                             "(--keep-going runs every gate)"))
            continue
        opts = cfg.options
        if episodes is not None and gate.episodes_override and getattr(opts, "episodes", None) is not None:
            opts = opts.model_copy(update={"episodes": episodes})
            cfg = cfg.model_copy(update={"options": opts})
        seeds, n_episodes = _gate_seeds(opts, inputs.release)
        ctx = RunContext(
            workspace=inputs.workspace, candidate=inputs.candidate, baseline=inputs.baseline,
            release=inputs.release, release_path=inputs.release_path, processor=inputs.processor,
            config=cfg, seeds=seeds, episodes=n_episodes,
            artifacts_dir=stage_dir / "artifacts" / cfg.name, report_dir=stage_dir,
            earlier={r.gate: r for r in results}, progress=progress)
        t0 = time.perf_counter()
        result = gate.run(ctx)
        timings[cfg.name] = time.perf_counter() - t0
        if not isinstance(result, GateResult) or result.gate != cfg.name:
            raise IlgateError(f"gate {cfg.name!r} broke the gate contract: run() must return its own "
                              f"GateResult, got {type(result).__name__}")
        results.append(result)
        if result.status == GateStatus.FAIL and first_failure is None:
            first_failure = cfg.name
    return results, timings


def _write_evidence(inputs: RunInputs, run_id: str, refs: dict[str, Any], results: list[GateResult],
                    timings: dict[str, float], stage_dir: Path, final_dir: Path,
                    record: bool = True) -> RunOutcome:
    # Late imports keep the gate contract free of the reporting stack (matplotlib).
    from ilgate.decision import build_decision, write_decision
    from ilgate.report.build import build_report, write_report

    ws = inputs.workspace
    atomic_write_bytes(stage_dir / GATE_SNAPSHOT, inputs.gate_file.read_bytes())
    report = build_report(run_id=run_id, inputs=refs, ladder=inputs.ladder, results=results,
                          candidate=inputs.candidate, baseline=inputs.baseline,
                          release=inputs.release, processor=inputs.processor,
                          timings={"gates_s": timings})
    rendered = write_report(stage_dir, report, candidate=inputs.candidate)
    ledger = Ledger(ws.ledger)
    decision = build_decision(
        report=report, report_rel=rel_path(ws.root, final_dir / "report.json"),
        rendered={name: {"path": rel_path(ws.root, final_dir / name), "sha256": sha}
                  for name, sha in rendered.items()},
        ladder=inputs.ladder.name, task=inputs.release.task_card.task,
        rollback=ledger.last_approved(inputs.ladder.name, inputs.release.task_card.task,
                                      exclude=refs["checkpoint"]["id"]))
    write_decision(stage_dir / "decision.json", decision)
    _swap_into_place(stage_dir, final_dir)
    if record and decision.decision == "promote":
        ledger.append_promotion(decision, rel_path(ws.root, final_dir / "decision.json"))
    return RunOutcome(run_id=run_id, decision=decision.decision, rubber_stamp=decision.rubber_stamp,
                      report_dir=final_dir, report_path=final_dir / "report.json",
                      decision_path=final_dir / "decision.json", results=tuple(results))


def _swap_into_place(stage_dir: Path, final_dir: Path) -> None:
    """Replace ``final_dir`` by ``stage_dir`` (a re-run overwrites its own earlier report)."""
    old = final_dir.with_name(f".old-{final_dir.name}-{os.getpid()}")
    if final_dir.exists():
        os.replace(final_dir, old)
    os.replace(stage_dir, final_dir)
    shutil.rmtree(old, ignore_errors=True)
