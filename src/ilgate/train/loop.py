"""ilgate's training loop: one rung (stage), one release, one processor, one seed → one checkpoint.

`fit` (:mod:`ilgate.train.fit`) is the one loop every stage trains through; `train` adds what a
checkpoint needs around it: the workspace, resume, progress and the manifest.

Deterministic on CPU: the weights are initialised after `torch.manual_seed(seed)`, the batch of
step s is a function of (seed, s) (`EpochSampler`), and torch's RNG (dropout, the VAE's sample)
is reseeded from (seed, s) before every step, so an interrupted run resumed from a saved step
continues exactly as if it had never stopped. Only the train split is sampled; the val split is
scored every `val_every` steps in eval mode; every loss component is recorded at every step.

Normalisation statistics reach the policy only from the frozen processor (`lerobot_stats`),
never from the release's `meta/stats.json`, which lerobot computes over all episodes.
"""

from __future__ import annotations

import contextlib
import platform
import resource
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel

import ilgate
from ilgate.errors import ConfigError, IlgateError
from ilgate.fsio import atomic_write_json, loads_json
from ilgate.hashing import digest, short_id
from ilgate.policies import TRAINABLE
from ilgate.policies.base import BatchSource, FeatureLayout, Stage, Timing, TrainablePolicy, layout_for
from ilgate.policies.checkpoint import (
    CheckpointManifest,
    Curve,
    Curves,
    Features,
    Measurements,
    read_manifest,
    verify_folder,
    write_checkpoint,
)
from ilgate.processor import ProcessorManifest, lerobot_stats, load_processor
from ilgate.provenance import code_commit, code_digest, dependencies, lock_digest
from ilgate.release.frames import EpisodeArrays, read_frames
from ilgate.release.freeze import load_release
from ilgate.release.manifest import ReleaseManifest
from ilgate.train import state as train_state
from ilgate.train.config import TrainConfig, check_overrides, train_config
from ilgate.train.devices import Replicas, replicas
from ilgate.train.fit import deterministic, fit, optimizer
from ilgate.workspace import Workspace

StepCallback = Callable[[int, dict[str, float]], None]


class _Interrupt:
    """Turns Ctrl-C into a flag read at step boundaries, so the saved state is always whole."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:  # a second Ctrl-C stops at once
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def split_frames(release, root, layout: FeatureLayout, split: str,
                 extra: tuple[str, ...] = ()) -> EpisodeArrays | None:
    """The frames of a split's episodes, the layout's columns (and those of ``extra`` the release
    has) only; None for an empty split."""
    episodes = release.split_episodes(split)
    if not episodes:
        return None
    columns = list(dict.fromkeys([*layout.observation_keys, layout.action_key,
                                  *(c for c in extra if c in release.schema_)]))
    return read_frames(root, columns, episodes)


def _warm_start(ws: Workspace, checkpoint: str, stage: str, policy_cfg: Any) -> tuple[str, dict]:
    """The verified weights of ``checkpoint`` to start ``stage`` from: same stage, same network."""
    from safetensors.torch import load_file

    m = read_manifest(ws, checkpoint)
    # Every file re-hashed against its manifest; the weights are then read once, below (no need to
    # build the inference policy load_checkpoint would).
    verify_folder(ws.checkpoint_dir(m.checkpoint_id), m.files, m.checkpoint_id)
    if m.stage != stage:
        raise ConfigError(f"cannot warm-start {stage} from {m.checkpoint_id}, a {m.stage} checkpoint")
    if m.policy_config != policy_cfg.model_dump(mode="json"):
        raise ConfigError(
            f"cannot warm-start from {m.checkpoint_id}: its policy config differs from this run's "
            "(the network would not be the same)"
        )
    weights = ws.checkpoint_dir(m.checkpoint_id) / "model.safetensors"
    if not weights.is_file():
        raise ConfigError(f"checkpoint {m.checkpoint_id} has no model.safetensors to warm-start from")
    return m.checkpoint_id, load_file(str(weights))


def _limitations(
    stage: Stage, tcfg: TrainConfig, has_val: bool, policy_cfg: Any, world_size: int = 1
) -> list[str]:
    notes = [
        f"bit-for-bit reproducible on CPU with the same torch build ({tcfg.num_threads} training thread(s))",
        "validation loss is computed in eval mode (dropout off)",
    ]
    if world_size > 1:
        notes.append(
            f"trained data-parallel on {world_size} replicas (each step one global batch of "
            f"{tcfg.batch_size} frames, gradients averaged): repeatable with {world_size} replicas, not "
            "bit-identical to another replica count (loss shares, reduction order and dropout masks differ)"
        )
    notes += stage.limitations(policy_cfg)
    if not has_val:
        notes.append("the release has no val split: no validation curve")
    if tcfg.device != "cpu":
        notes.append(f"trained on {tcfg.device}: runs are not claimed to be bit-for-bit reproducible")
    return notes


class _Curves:
    def __init__(self, saved: dict | None = None):
        saved = saved or {"train": {"step": [], "values": {}}, "val": {"step": [], "values": {}}}
        self.data = saved

    def add(self, split: str, step: int, values: dict[str, float]) -> None:
        for name, value in values.items():
            if not np.isfinite(value):
                raise IlgateError(f"training diverged at step {step}: {split} {name} = {value}; "
                                  "lower train.lr or raise train.grad_clip_norm's strictness")
        curve = self.data[split]
        n = len(curve["step"])
        curve["step"].append(step)
        for name, value in values.items():
            if name not in curve["values"]:
                if n:
                    raise IlgateError(f"loss component {name!r} appeared at step {step}, not from the start")
                curve["values"][name] = []
            curve["values"][name].append(float(value))

    def model(self) -> Curves:
        return Curves(train=Curve(**self.data["train"]), val=Curve(**self.data["val"]))


def _progress(enabled: bool, total: int, description: str):
    if not enabled:
        return contextlib.nullcontext(None)
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("loss {task.fields[loss]}"), TextColumn("val {task.fields[val]}"),
                    TextColumn("{task.fields[rate]} steps/s"), TimeRemainingColumn(),
                    console=Console(stderr=True), transient=False)


def train(ws: Workspace, stage: str, release_id: str, processor_id: str, config: dict | None = None,
          seed: int = 0, progress: bool = True, *, resume: bool = True, save_every: int = 200,
          callback: StepCallback | None = None, init_from: str | None = None) -> CheckpointManifest:
    """Train one stage and write its checkpoint; returns the checkpoint manifest.

    init_from: a checkpoint of the same stage and network whose weights (verified, from its
    model.safetensors) are the start instead of a fresh initialisation (``dagger --finetune``);
    it is part of the run's identity and named in the checkpoint's limitations.

    config: ``{"policy": {...}, "train": {...}}`` overrides of the stage's defaults (see
    :mod:`ilgate.train.config`). resume: pick up this run's saved state (and return at once if
    it already finished); False starts over. save_every: steps between saved states (not hashed:
    it changes nothing in the result). callback(step, losses) runs after every step.
    """
    if stage not in TRAINABLE:
        raise ConfigError(f"unknown stage {stage!r}; known: {', '.join(TRAINABLE)}")
    if save_every < 1:
        raise ConfigError(f"save_every must be >= 1, got {save_every}")
    run = _plan(ws, stage, release_id, processor_id, config, seed, init_from)
    finished = _finished_run(run, resume)
    if finished is not None:
        return finished
    train_data, val_data = _frames(run)
    started = time.perf_counter()
    with deterministic(run.tcfg.num_threads), _Interrupt() as interrupt:
        session = _resume(run, train_data, val_data, resume, started)
        session_s = _loop(run, session, interrupt, progress, save_every, callback)
        manifest = _seal(run, session, session_s)
    return _published(run, manifest)


@dataclass(frozen=True)
class _Run:
    """What one training run is before it trains: its inputs resolved, and the identity
    (``inputs``) that names its scratch folder and that a resumed state must match."""

    ws: Workspace
    stage: str
    stage_def: Stage
    seed: int
    release: ReleaseManifest
    root: Path  # the release's LeRobotDataset folder
    proc: ProcessorManifest
    layout: FeatureLayout
    policy_cfg: BaseModel  # the stage's own config class
    tcfg: TrainConfig
    reps: Replicas
    timing: Timing
    commit: str
    dirty: bool
    deps_digest: str
    key_versions: dict[str, str]
    inputs: dict[str, Any]  # hashed: canonical JSON values
    warm: tuple[str, dict] | None  # (checkpoint id, weights) of a warm start
    run_dir: Path  # scratch folder of saved states, named by the digest of inputs

    @property
    def done(self) -> Path:
        return self.run_dir / train_state.DONE_FILE


def _plan(ws: Workspace, stage: str, release_id: str, processor_id: str, config: dict | None, seed: int,
          init_from: str | None) -> _Run:
    """The run's release, processor, configs and replicas, and the inputs that determine its weights."""
    stage_def = TRAINABLE[stage]
    overrides = check_overrides(config)
    release, root = load_release(ws, release_id)
    proc = load_processor(ws, processor_id)
    if proc.release_id != release.release_id:
        raise ConfigError(f"processor {proc.processor_id} was frozen for release {proc.release_id}, "
                          f"not {release.release_id}")
    layout = layout_for(release, proc)
    policy_cfg = stage_def.config(overrides["policy"], layout)
    tcfg = train_config(overrides["train"], stage_def.train_defaults)
    reps = replicas(tcfg.device, tcfg.batch_size)  # alone, or one of accelerate launch's processes
    timing = stage_def.timing(policy_cfg)
    commit, dirty = code_commit()
    deps_digest, key_versions = lock_digest(), dependencies()[1]
    # What determines the weights (and so the saved state a resume may continue): not the git
    # commit, which a README edit moves.
    inputs = {
        "release_id": release.release_id,
        "processor_id": proc.processor_id,
        "stage": stage,
        "policy_config": policy_cfg.model_dump(mode="json"),
        "train_config": tcfg.model_dump(mode="json"),
        "seed": seed,
        "code_digest": code_digest(),
        "dependencies": deps_digest,
    }
    if reps.world_size > 1:
        inputs["world_size"] = reps.world_size
    warm = _warm_start(ws, init_from, stage, policy_cfg) if init_from else None
    if warm is not None:
        inputs["init_from"] = warm[0]
    run_dir = ws.scratch() / "train" / short_id("train", digest(inputs))
    return _Run(ws, stage, stage_def, seed, release, root, proc, layout, policy_cfg, tcfg, reps, timing,
                commit, dirty, deps_digest, key_versions, inputs, warm, run_dir)


def _finished_run(run: _Run, resume: bool) -> CheckpointManifest | None:
    """The checkpoint this run already wrote (when resuming and it is intact); else None, after
    clearing any saved state when starting over."""
    if resume and run.done.is_file():
        finished = _finished(run.ws, run.done)
        if finished is not None:
            return finished
    if not resume and run.reps.main:
        train_state.clear_state(run.run_dir)
        run.done.unlink(missing_ok=True)
    run.reps.barrier()
    return None


def _frames(run: _Run) -> tuple[EpisodeArrays, EpisodeArrays | None]:
    """The train split's frames (required) and the val split's (None: the release has none)."""
    extra = run.stage_def.extra_columns
    train_data = split_frames(run.release, run.root, run.layout, "train", extra)
    if train_data is None:
        raise ConfigError(f"release {run.release.release_id} has no train episodes")
    return train_data, split_frames(run.release, run.root, run.layout, "val", extra)


@dataclass(frozen=True)
class _Session:
    """One process's training session: the policy and optimizer at ``start``, and what it records."""

    policy: TrainablePolicy
    opt: torch.optim.Optimizer
    train_src: BatchSource
    val_src: BatchSource | None
    start: int  # the step it starts at: 0, or the saved state's
    curves: _Curves
    wall_before: float  # seconds earlier sessions of this run trained
    started: float  # perf_counter when this session began (after reading the frames)


def _resume(run: _Run, train_data: EpisodeArrays, val_data: EpisodeArrays | None, resume: bool,
            started: float) -> _Session:
    """The policy at its first step: initialised after ``torch.manual_seed(seed)`` (or warm-started),
    then, when resuming, the saved state's weights, optimizer, curves and step."""
    torch.manual_seed(run.seed)
    policy = run.stage_def.build(run.policy_cfg, run.layout, lerobot_stats(run.proc), run.tcfg.device)
    module = policy.module
    if run.warm is not None:
        module.load_state_dict(run.warm[1], strict=True)  # shapes checked in _warm_start
    run.reps.same_start(module)
    train_src = policy.batches(train_data)
    val_src = policy.batches(val_data) if val_data is not None else None
    opt = optimizer(module, run.tcfg)
    saved = train_state.load_state(run.run_dir, module, opt) if resume else None
    return _Session(policy, opt, train_src, val_src, start=saved["step"] if saved else 0,
                    curves=_Curves(saved["curves"] if saved else None),
                    wall_before=saved["wall_time_s"] if saved else 0.0, started=started)


def _snapshot(run: _Run, session: _Session, step: int) -> None:
    """Save the state a resume continues from (the main process only: the replicas' are the same)."""
    if run.reps.main:
        train_state.save_state(run.run_dir, step, session.policy.module, session.opt, {
            "curves": session.curves.data, "inputs": run.inputs,
            "wall_time_s": session.wall_before + time.perf_counter() - session.started})


def _loop(run: _Run, session: _Session, interrupt: _Interrupt, progress: bool, save_every: int,
          callback: StepCallback | None) -> float:
    """Steps ``session.start``..``steps`` through `fit`: curves, saved states, progress, Ctrl-C.
    Returns the seconds this session trained."""
    tcfg, reps, start = run.tcfg, run.reps, session.start
    last_val = "-"
    session_start = time.perf_counter()
    with _progress(progress and reps.main, tcfg.steps, f"train {run.stage}") as bar:
        task = bar.add_task(f"train {run.stage}", total=tcfg.steps, completed=start, loss="-", val="-",
                            rate="-") if bar else None
        for s in fit(session.policy, session.opt, session.train_src, session.val_src, tcfg, run.seed, start,
                     replicas=reps):
            done_steps, parts = s.step, s.parts
            session.curves.add("train", done_steps, parts)
            if s.val is not None:
                session.curves.add("val", done_steps, s.val)
                last_val = f"{s.val['loss']:.4f}"
            if done_steps % save_every == 0 and done_steps < tcfg.steps:
                _snapshot(run, session, done_steps)
            if callback is not None and reps.main:
                callback(done_steps, parts)
            if bar is not None:
                rate = (done_steps - start) / max(time.perf_counter() - session_start, 1e-9)
                bar.update(task, completed=done_steps, loss=f"{parts['loss']:.4f}", val=last_val,
                           rate=f"{rate:.1f}")
            if reps.any(interrupt.requested) and done_steps < tcfg.steps:
                _snapshot(run, session, done_steps)
                raise IlgateError(f"interrupted after step {done_steps} of {tcfg.steps}; the state is saved: "
                                  "re-run the same command to resume")
    return time.perf_counter() - session_start


def _seal(run: _Run, session: _Session, session_s: float) -> CheckpointManifest | None:
    """The trained policy written as a checkpoint with its manifest (the main process; None elsewhere)."""
    tcfg, layout, timing, start = run.tcfg, run.layout, run.timing, session.start
    fields = {
        "release_id": run.release.release_id,
        "processor_id": run.proc.processor_id,
        "stage": run.stage,
        "family": run.stage_def.family,
        "policy_config": run.policy_cfg.model_dump(mode="json"),
        "train_config": tcfg.model_dump(mode="json"),
        "seed": run.seed,
        "steps": tcfg.steps,
        "n_obs_steps": timing.n_obs_steps,
        "chunk_size": timing.chunk_size,
        "n_action_steps": timing.n_action_steps,
        "controller_rate_hz": float(layout.fps),
        "request_rate_hz": layout.fps / timing.n_action_steps,
        "aggregation": timing.aggregation,
        "aggregation_weight": timing.temporal_ensemble_coeff,
        "features": Features.of(layout),
        "code_commit": run.commit,
        "code_dirty": run.dirty,
        "code_digest": code_digest(),
        "dependencies_digest": run.deps_digest,
        "key_versions": run.key_versions,
        "curves": session.curves.model(),
        "evaluator_version": ilgate.EVALUATOR_VERSION,
        "device": tcfg.device,
        "world_size": run.reps.world_size,
        "limitations": _limitations(
            run.stage_def, tcfg, session.val_src is not None, run.policy_cfg, run.reps.world_size
        )
        + (
            [f"warm-started from {run.warm[0]} (its weights, not a fresh initialisation, were step 0)"]
            if run.warm is not None
            else []
        ),
        "measurements": Measurements(
            wall_time_s=session.wall_before + time.perf_counter() - session.started,
            steps_per_s=(tcfg.steps - start) / max(session_s, 1e-9),
            resumed_from_step=start or None,
            torch_threads=torch.get_num_threads(),
            peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            machine=f"{platform.platform()} {platform.processor() or platform.machine()}",
            device_name=torch.cuda.get_device_name() if tcfg.device == "cuda" else None,
        ),
    }
    session.policy.module.eval()
    return write_checkpoint(run.ws, session.policy, fields) if run.reps.main else None


def _published(run: _Run, manifest: CheckpointManifest | None) -> CheckpointManifest:
    """Mark the run done and drop its saved state; every replica returns the main process's checkpoint."""
    if run.reps.main:
        atomic_write_json(run.done, {"checkpoint_id": manifest.checkpoint_id})
        train_state.clear_state(run.run_dir)
    checkpoint_id = run.reps.from_main(manifest.checkpoint_id if manifest else None)
    return manifest if manifest is not None else read_manifest(run.ws, checkpoint_id)


def _finished(ws: Workspace, done) -> CheckpointManifest | None:
    """The checkpoint a finished run wrote, if it is still intact; else None (train again)."""
    try:
        checkpoint_id = loads_json(done.read_bytes())["checkpoint_id"]
        manifest = read_manifest(ws, checkpoint_id)
        verify_folder(ws.checkpoint_dir(manifest.checkpoint_id), manifest.files, manifest.checkpoint_id)
    except (IlgateError, LookupError, TypeError, ValueError):  # unreadable or not an object: train again
        return None
    return manifest
