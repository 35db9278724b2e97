"""Closed-loop success of a study cell (beyond seed 000, which reports offline MSE and best-case
rollouts only).

A cell's selected weights are written as an ordinary checkpoint (`manifests/checkpoints/`,
verified and loaded by `load_checkpoint` like any other, so `ilgate gate run --checkpoint` can
re-gate it) and rolled out by the simulation gate itself — the same gate, options and held-out
seeds (`seed`, `scene`, `horizon`, calibration epochs) as the workspace's gate file gives the
ladder, with the study's own episode count. The study judges no threshold: it reads the gate's
per-episode outcomes.
"""

from __future__ import annotations

import platform
import resource
import shutil
import uuid
from pathlib import Path
from typing import Any

import torch

import ilgate
from ilgate.gates.base import GateConfig, RunContext
from ilgate.gates.config import load_gate_file
from ilgate.gates.runner import held_out_seeds
from ilgate.gates.simulation import SimulationGate, SimulationOptions, SimulationSummary, held_out_epochs
from ilgate.parallel import SERIAL, Parallel
from ilgate.policies.base import FeatureLayout
from ilgate.policies.checkpoint import (
    CheckpointManifest,
    Features,
    Measurements,
    load_checkpoint,
    write_checkpoint,
)
from ilgate.processor import ProcessorManifest
from ilgate.provenance import code_commit, code_digest, dependencies, lock_digest
from ilgate.release.manifest import ReleaseManifest
from ilgate.study.cell import TrainedCell, window_stage
from ilgate.verdicts import GateStatus
from ilgate.workspace import Workspace

GATE = SimulationGate()


def simulation_options(ws: Workspace, episodes: int | None, horizon: int | None) -> SimulationOptions:
    """The gate file's simulation options (the ladder's held-out seeds), with the study's counts."""
    opts = SimulationOptions()
    if ws.gate_file.is_file():
        ladder = load_gate_file(ws.gate_file)
        if GATE.name in ladder.order:
            opts = ladder.gate(GATE.name).options_as(SimulationOptions)
    update: dict[str, Any] = {}
    if episodes is not None:
        update["episodes"] = episodes
    if horizon is not None:
        update["horizon"] = horizon
    return opts.model_copy(update=update)


def bias_epochs(release: ReleaseManifest, opts: SimulationOptions) -> dict[str, Any]:
    """The calibration epochs the gate biases observations with, and whether train saw them."""
    epochs = list(opts.epochs) if opts.epochs is not None else held_out_epochs(release)
    train = set(release.split_episodes("train"))
    seen = {ep.groups.get("calibration_epoch") for ep in release.episodes if ep.episode_index in train}
    return {"epochs": epochs, "held_out": not (set(epochs) & seen)}


def write_cell_checkpoint(ws: Workspace, cell: TrainedCell, release: ReleaseManifest, proc: ProcessorManifest,
                          layout: FeatureLayout) -> CheckpointManifest:
    """The cell's selected weights as a checkpoint, with the manifest `ilgate train` writes."""
    rec = cell.record
    stage = window_stage(rec["stage"])
    timing = stage.timing(cell.policy_cfg)
    commit, dirty = code_commit()
    threads = cell.tcfg.num_threads
    fields = {
        "release_id": release.release_id,
        "processor_id": proc.processor_id,
        "stage": rec["stage"],
        "family": stage.family,
        "policy_config": cell.policy_cfg.model_dump(mode="json"),
        "train_config": cell.tcfg.model_dump(mode="json"),
        "seed": rec["seed"],
        "steps": rec["steps_run"],
        "n_obs_steps": timing.n_obs_steps,
        "chunk_size": timing.chunk_size,
        "n_action_steps": timing.n_action_steps,
        "controller_rate_hz": float(layout.fps),
        "request_rate_hz": layout.fps / timing.n_action_steps,
        "aggregation": timing.aggregation,
        "aggregation_weight": timing.temporal_ensemble_coeff,
        "features": Features.of(layout),
        "code_commit": commit,
        "code_dirty": dirty,
        "code_digest": code_digest(),
        "dependencies_digest": lock_digest(),
        "key_versions": dependencies()[1],
        "curves": cell.curves,
        "evaluator_version": ilgate.EVALUATOR_VERSION,
        "device": cell.tcfg.device,
        "limitations": [
            f"trained by `ilgate study window`, preset {rec['preset']}: the weights of step "
            f"{rec['best_step']} "
            f"of {rec['steps_run']} (the best val {rec['monitor']}); the curves run to step "
            f"{rec['steps_run']}"
            + (" (early stopping)" if rec["stopped_early"] else ""),
            f"bit-for-bit reproducible on CPU with the same torch build ({threads} training thread(s))",
            "validation loss is computed in eval mode (dropout off)",
            "predicts one action per step (chunk_size = n_action_steps = 1)",
        ],
        "measurements": Measurements(
            wall_time_s=cell.train_s,
            steps_per_s=rec["steps_run"] / max(cell.train_s, 1e-9),
            resumed_from_step=None,
            torch_threads=threads,
            peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            machine=f"{platform.platform()} {platform.processor() or platform.machine()}",
        ),
    }
    cell.policy.module.eval()
    return write_checkpoint(ws, cell.policy, fields)


def closed_loop(
    ws: Workspace,
    checkpoint_id: str,
    release: ReleaseManifest,
    release_path: Path,
    proc: ProcessorManifest,
    opts: SimulationOptions,
    parallel: Parallel = SERIAL,
) -> dict[str, Any]:
    """The simulation gate's rollouts of one checkpoint: per-episode outcomes, or why it skipped."""
    policy = load_checkpoint(ws, checkpoint_id)
    threads = torch.get_num_threads()  # load_checkpoint pins one inference thread; put it back after
    # The gate's own artifacts go to scratch; the study keeps outcomes.
    scratch = ws.scratch() / f"study-sim-{uuid.uuid4().hex}"
    try:
        ctx = RunContext(
            workspace=ws, candidate=policy, baseline=None, release=release, release_path=Path(release_path),
            processor=proc, config=GateConfig(name=GATE.name, owner=GATE.owner, options=opts),
            seeds=held_out_seeds(release, opts.seed, opts.episodes), episodes=opts.episodes,
            artifacts_dir=scratch / "artifacts" / GATE.name, report_dir=scratch, parallel=parallel)
        run = GATE.measure(ctx)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        torch.set_num_threads(threads)
    if run.result.status is GateStatus.SKIPPED or not isinstance(run.summary, SimulationSummary):
        return {
            "checkpoint_id": checkpoint_id,
            "skipped": run.result.reason or "the simulation gate did not run",
        }
    m = run.result.metrics
    return {
        "checkpoint_id": checkpoint_id,
        "skipped": None,
        "seeds": [e.seed for e in run.summary.episodes],
        "successes": run.summary.successes,
        "episode_length_mean": m.get("episode_length_mean"),
        "contact_force_events": m.get("contact_force_events"),
        "projection_rate": m.get("projection_rate"),
        "underrun_rate": m.get("underrun_rate"),
    }
